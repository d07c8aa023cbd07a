"""The planted one-line bugs of the mutation check (tools/mutation/run.py), per core module.

Each mutant: the file (repository-relative), the exact original text (must occur exactly once in the file:
tests/test_mutation_list.py fails when the code moves on and the list rots), its replacement, and the tests that
should catch it (pytest node ids or files, run with ``-m "not slow"``). ``equivalent``: a mutant that changes no
behaviour, with the reason; it is listed for the record, not run and not counted. ``survivor_reason``: why a
mutant that survives is accepted (a known gap, reported as such).

Packages (the report's rows): physics (guidewire_sim/core/physics), episode (guidewire_sim/core/episode.py),
observation (nav_policy/core/observation.py), imaging (C-arm and DRR, guidewire_sim/core/imaging), fbg
(guidewire_sim/core/sensors/fbg.py and fbg_shape/core), motion (fluoro_motion/core live update).
"""
from __future__ import annotations

from dataclasses import dataclass

PACKAGE_ROOTS = ('ros_ws/src/guidewire_sim', 'ros_ws/src/nav_policy', 'ros_ws/src/fbg_shape',
                 'ros_ws/src/fluoro_motion', 'ros_ws/src/guidewire_bringup')
_CORE = 'ros_ws/src/guidewire_sim/guidewire_sim/core/'
KERNEL_FILES = tuple(_CORE + f'physics/{name}.py' for name in ('rod_kernels', 'rod_solver', 'step_kernels'))
#: kernel module -> the kernel modules whose compiled functions a change of it makes stale (itself and its callers)
KERNEL_DEPENDENTS = {'rod_kernels': ('rod_kernels', 'rod_solver', 'step_kernels'), 'rod_solver': ('rod_solver',),
                     'step_kernels': ('step_kernels',)}

_GS_TEST = 'ros_ws/src/guidewire_sim/test/'
_NP_TEST = 'ros_ws/src/nav_policy/test/'
_FBG_TEST = 'ros_ws/src/fbg_shape/test/'
_FM_TEST = 'ros_ws/src/fluoro_motion/test/'

ROD_SOLVER = _CORE + 'physics/rod_solver.py'
ROD_KERNELS = _CORE + 'physics/rod_kernels.py'
STEP_KERNELS = _CORE + 'physics/step_kernels.py'
CONTACT = _CORE + 'physics/contact.py'
SIMULATOR = _CORE + 'physics/simulator.py'
EPISODE = _CORE + 'episode.py'
OBSERVATION = 'ros_ws/src/nav_policy/nav_policy/core/observation.py'
DRR = _CORE + 'imaging/drr.py'
CARM = _CORE + 'imaging/carm.py'
FBG = _CORE + 'sensors/fbg.py'
LIVE_UPDATE = 'ros_ws/src/fluoro_motion/fluoro_motion/core/live_update.py'
FBG_SO3 = 'ros_ws/src/fbg_shape/fbg_shape/core/so3.py'

PHYSICS_TESTS = (_GS_TEST + 'test_friction.py', _GS_TEST + 'test_contact_motion.py', _GS_TEST + 'test_physics.py')
EPISODE_TESTS = (_GS_TEST + 'test_episode_judge.py',
                 'tests/test_guidewire_sim_node.py::test_episode_judge_outcomes_on_ybif')
OBSERVATION_TESTS = (_NP_TEST + 'test_observation.py', _NP_TEST + 'test_observation_switch.py')
DRR_TESTS = (_GS_TEST + 'test_attenuation.py', _GS_TEST + 'test_drr.py')
CARM_TESTS = (_GS_TEST + 'test_carm.py',)
FBG_TESTS = (_GS_TEST + 'test_fbg_sensor.py',)
FBG_SHAPE_TESTS = (_FBG_TEST + 'test_reconstruction.py',)
LIVE_TESTS = (_FM_TEST + 'test_live_update_rate.py', _FM_TEST + 'test_live_update.py')

#: never run for a mutant: command-line round trips through subprocesses (slow, and the module tests above
#: already cover the code they reach)
DESELECT = (_GS_TEST + 'test_physics.py::test_cli_verify_and_run',
            _GS_TEST + 'test_drr.py::test_cli_fluoro_bench_and_render')


@dataclass(frozen=True)
class Mutant:
    id: str
    package: str
    file: str
    original: str
    replacement: str
    tests: tuple[str, ...]
    note: str = ''
    equivalent: str = ''
    survivor_reason: str = ''


def _m(id, package, file, original, replacement, tests, note='', **kw) -> Mutant:
    return Mutant(id, package, file, original, replacement, tuple(tests), note, **kw)


MUTANTS: list[Mutant] = [
    # ------------------------------------------------------------------------------------------------ physics
    _m('rod_solver.wall_slip_sign', 'physics', ROD_SOLVER,
       'r = (dx[0] - wall_disp[i, 0], dx[1] - wall_disp[i, 1], dx[2] - wall_disp[i, 2])',
       'r = (dx[0] + wall_disp[i, 0], dx[1] + wall_disp[i, 1], dx[2] + wall_disp[i, 2])',
       PHYSICS_TESTS, 'issue 42: friction against a moving wall (slip dx + w)'),
    _m('rod_solver.slip_not_tangential', 'physics', ROD_SOLVER,
       'rn = dot(r, nv)', 'rn = 0.0', PHYSICS_TESTS, 'friction also resists motion along the contact normal'),
    _m('rod_solver.coulomb_not_capped', 'physics', ROD_SOLVER,
       'fs = mu * N / um', 'fs = mu * N / eps_s', PHYSICS_TESTS, 'sliding friction force grows with the slip'),
    _m('rod_solver.stick_energy_factor', 'physics', ROD_SOLVER,
       'E += mu * N * um * um / (2.0 * eps_s)', 'E += mu * N * um * um / eps_s', PHYSICS_TESTS,
       'sticking friction energy inconsistent with its gradient'),
    _m('rod_solver.contact_gradient_half', 'physics', ROD_SOLVER,
       'grad[base + k] += kc * s * nv[k]', 'grad[base + k] += 0.5 * kc * s * nv[k]', PHYSICS_TESTS,
       'wall penalty gradient halved (energy and gradient disagree)'),
    _m('rod_kernels.kappa2_sign', 'physics', ROD_KERNELS,
       'k2 = -0.5 * dot(kb, add(m1e, m1f))', 'k2 = 0.5 * dot(kb, add(m1e, m1f))', PHYSICS_TESTS,
       'material curvature component 2 sign'),
    _m('rod_kernels.capsule_radius_swapped', 'physics', ROD_KERNELS,
       'sd = norm(d) - ((1.0 - t) * seg_r[s, 0] + t * seg_r[s, 1])',
       'sd = norm(d) - (t * seg_r[s, 0] + (1.0 - t) * seg_r[s, 1])', PHYSICS_TESTS,
       'tapered capsule radius interpolated the wrong way'),
    _m('step_kernels.wall_displacement_sign', 'physics', STEP_KERNELS,
       'wall[i, k] = ((1 - t) * (pts_new[ia, k] - pts_old[ia, k])',
       'wall[i, k] = ((1 - t) * (pts_old[ia, k] - pts_new[ia, k])', PHYSICS_TESTS,
       'wall motion at the contact point: first end reversed'),
    _m('step_kernels.normal_force_half', 'physics', STEP_KERNELS,
       'normal_force[i] = contact_stiffness * sd[i]', 'normal_force[i] = 0.5 * contact_stiffness * sd[i]',
       PHYSICS_TESTS, 'lagged normal force (and so friction) halved'),
    _m('contact.grid_ignores_motion', 'physics', CONTACT,
       'pad = r_max + max_displacement_mm + 1.0', 'pad = r_max + 1.0', PHYSICS_TESTS,
       'candidate grid not inflated by the motion bound'),
    _m('contact.wire_radius_added', 'physics', CONTACT,
       "seg_r = np.stack([segs['ra'], segs['rb']], axis=1) - wire_radius_mm",
       "seg_r = np.stack([segs['ra'], segs['rb']], axis=1) + wire_radius_mm", PHYSICS_TESTS,
       'allowed lumen wider than the vessel'),
    _m('simulator.push_limit_ignored', 'physics', SIMULATOR,
       'if push > cfg.max_push_force_n:', 'if push > 10.0 * cfg.max_push_force_n:', PHYSICS_TESTS,
       "the driver's force limit ten times too high"),
    # ------------------------------------------------------------------------------------------------ episode
    _m('episode.wrong_branch_radius', 'episode', EPISODE,
       'diameter = 2.0 * float(self._radius[wrong][0])',
       'diameter = float(self._radius[wrong][0])',
       EPISODE_TESTS, 'issue 42: the failure distance a radius instead of a diameter'),
    _m('episode.continuation_radius', 'episode', EPISODE,
       'diameter = 2.0 * float(self._radius[bid][min(j.index + 1, len(self._radius[bid]) - 1)])',
       'diameter = float(self._radius[bid][min(j.index + 1, len(self._radius[bid]) - 1)])',
       EPISODE_TESTS, 'past the junction along a path branch: a radius'),
    _m('episode.no_walk_up', 'episode', EPISODE,
       'while self._parent[wrong] not in self.path:', 'while False:',
       EPISODE_TESTS, 'a wrong subtree measured from its own junction'),
    _m('episode.timeout_strict', 'episode', EPISODE,
       'if elapsed_s >= self.time_limit_s:', 'if elapsed_s > self.time_limit_s:', EPISODE_TESTS,
       'timeout one instant late'),
    _m('episode.timeout_per_mm', 'episode', EPISODE,
       'TIMEOUT_S_PER_MM = 0.15', 'TIMEOUT_S_PER_MM = 0.05', EPISODE_TESTS,
       'time limit 1x instead of 3x the time at 20 mm/s'),
    _m('episode.jam_count_never_resets', 'episode', EPISODE,
       'self.steps = 0 if converged else self.steps + 1', 'self.steps = self.steps + (not converged)',
       EPISODE_TESTS, 'a converged step does not reset the jam count'),
    # -------------------------------------------------------------------------------------------- observation
    _m('observation.switch_half_diameter', 'observation', OBSERVATION,
       'while k < njunc and s_tip > path.junction_arc_mm[k] + path.junctions[k].diameter_mm:',
       'while k < njunc and s_tip > path.junction_arc_mm[k] + 0.5 * path.junctions[k].diameter_mm:',
       OBSERVATION_TESTS, 'issue 42: the switch to the next bifurcation at 0.5 diameters'),
    _m('observation.lambda_not_clipped', 'observation', OBSERVATION,
       'lam = min(dist_goal / lam0, cfg.lambda_clip)', 'lam = dist_goal / lam0', OBSERVATION_TESTS,
       'lambda leaves its bounds [0, 2]'),
    _m('observation.goal_distance', 'observation', OBSERVATION,
       's_goal = min(path.junction_arc_mm[k] + cfg.goal_diameters * path.junctions[k].diameter_mm,',
       's_goal = min(path.junction_arc_mm[k] + cfg.look_ahead_diameters * path.junctions[k].diameter_mm,',
       OBSERVATION_TESTS, 'local goal 1 instead of 2 diameters past the bifurcation'),
    _m('observation.curvature_direction', 'observation', OBSERVATION,
       'kvec = p[0] + p[2] - 2.0 * p[1]', 'kvec = p[0] - p[2]', OBSERVATION_TESTS,
       'tip bend direction taken as the chord'),
    _m('observation.look_ahead_radius', 'observation', OBSERVATION,
       'h = cfg.look_ahead_diameters * 2.0 * path.radius_at(s)', 'h = cfg.look_ahead_diameters * path.radius_at(s)',
       OBSERVATION_TESTS, 'zeta looks one radius, not one diameter, downstream'),
    _m('observation.wrong_branch_always', 'observation', OBSERVATION,
       'return along if off < path_distance_mm else 0.0', 'return along', OBSERVATION_TESTS,
       'wrong-branch depth also on the path side'),
    _m('observation.history_one_short', 'observation', OBSERVATION,
       'deque(maxlen=self.config.history_steps + 1)', 'deque(maxlen=self.config.history_steps)',
       OBSERVATION_TESTS, 'delayed terms n - 1 steps old'),
    _m('observation.dv_unscaled', 'observation', OBSERVATION,
       'dv = float(np.clip(np.dot(v, n_gamma) / cfg.speed_scale_mm_s, -2.0, 2.0))',
       'dv = float(np.clip(np.dot(v, n_gamma), -2.0, 2.0))', OBSERVATION_TESTS, 'd_v not divided by v_max'),
    _m('reward.direction_offset_sign', 'observation', OBSERVATION,
       'a = 2.0 / (1.0 + math.exp(5.0 * (omega - 0.1))) - 1.0',
       'a = 2.0 / (1.0 + math.exp(5.0 * (omega + 0.1))) - 1.0', OBSERVATION_TESTS, 'reward (a) shifted'),
    _m('reward.progress_sign', 'observation', OBSERVATION,
       'b = 0.5 * (1.0 - lambda_t)', 'b = 0.5 * (lambda_t - 1.0)', OBSERVATION_TESTS,
       'reward (b) rewards moving away'),
    # ------------------------------------------------------------------------------------------------ imaging
    _m('drr.water_offset_dropped', 'imaging', DRR,
       'np.clip(1.0 + np.asarray(hu, np.float32) / 1000.0, 0.0, None)',
       'np.clip(np.asarray(hu, np.float32) / 1000.0, 0.0, None)',
       DRR_TESTS, 'issue 42: CT attenuation without the water offset'),
    _m('drr.rim_not_clamped', 'imaging', DRR,
       'hu[rim] = np.minimum(hu[rim], native_blood_hu)', 'hu[rim] = hu[rim]', DRR_TESTS,
       'partial-volume rim keeps its contrast'),
    _m('drr.slab_shift_sign', 'imaging', DRR,
       'delta = q_def - self._fwd_q', 'delta = self._fwd_q - q_def', DRR_TESTS, 'slabs warped the wrong way'),
    _m('drr.no_stretch_weight', 'imaging', DRR,
       'return (img[:, 0] * fine[:, 2]).sum(0)', 'return img[:, 0].sum(0)', DRR_TESTS,
       'deformed slabs not weighted by their stretch along the ray'),
    _m('carm.principal_point_half_pixel', 'imaging', CARM,
       'cx = (c.width_px - 1) / 2.0 + c.principal_offset_px[0]', 'cx = c.width_px / 2.0 + c.principal_offset_px[0]',
       CARM_TESTS, 'principal point half a pixel off'),
    _m('carm.fy_from_u_spacing', 'imaging', CARM,
       'fy = c.source_to_detector_mm / c.pixel_spacing_mm[1]', 'fy = c.source_to_detector_mm / c.pixel_spacing_mm[0]',
       CARM_TESTS, 'anisotropic pixels: fy from the column spacing'),
    _m('carm.source_side', 'imaging', CARM,
       'self.source_mm = iso - c.source_to_isocenter_mm * self.beam_direction',
       'self.source_mm = iso + c.source_to_isocenter_mm * self.beam_direction', CARM_TESTS,
       'source on the detector side'),
    _m('carm.binned_offset', 'imaging', CARM,
       'principal_offset_px=tuple(o / factor for o in self.principal_offset_px))',
       'principal_offset_px=tuple(o for o in self.principal_offset_px))', CARM_TESTS,
       'binning keeps the principal offset in full-resolution pixels'),
    # ------------------------------------------------------------------------------------------------ fbg
    _m('fbg.bend_strain_sign', 'fbg', FBG,
       '- r * (kappa[:, :1] * np.cos(theta) + kappa[:, 1:] * np.sin(theta))',
       '+ r * (kappa[:, :1] * np.cos(theta) + kappa[:, 1:] * np.sin(theta))', FBG_TESTS,
       'the core inside a bend stretched'),
    _m('fbg.helix_term_sign', 'fbg', FBG,
       '+ r * r * layout.spin_rad_per_mm * np.asarray(twist_per_mm, float)[:, None])',
       '- r * r * layout.spin_rad_per_mm * np.asarray(twist_per_mm, float)[:, None])', FBG_TESTS,
       'helical core twist strain sign'),
    _m('fbg.photoelastic_sign', 'fbg', FBG,
       'return self.bragg_wavelength_nm * 1e3 * (1.0 - self.photoelastic_coefficient)',
       'return self.bragg_wavelength_nm * 1e3 * (1.0 + self.photoelastic_coefficient)', FBG_TESTS,
       'strain sensitivity (1 + p_e)'),
    _m('fbg.curvature_components', 'fbg', FBG,
       'kappa = np.column_stack([omega[:, 1], -omega[:, 0]])', 'kappa = np.column_stack([omega[:, 0], omega[:, 1]])',
       FBG_TESTS, 'curvature vector from the Darboux vector without the quarter turn'),
    _m('fbg.twist_coupling_inverted', 'fbg', FBG,
       'delta = (1.0 - twist_coupling) * alpha', 'delta = twist_coupling * alpha', FBG_TESTS,
       'bonded and free fibre swapped'),
    _m('fbg.body_temperature_side', 'fbg', FBG,
       'body = 0.5 * (1.0 + np.tanh((s - s_ins) / w))', 'body = 0.5 * (1.0 + np.tanh((s_ins - s) / w))',
       FBG_TESTS, 'body temperature outside the body'),
    _m('fbg.drift_time_constant', 'fbg', FBG,
       'a = math.exp(-dt / cfg.drift_time_constant_s)', 'a = math.exp(-dt)', FBG_TESTS,
       'temperature drift decorrelates in 1 s'),
    _m('fbg_shape.so3_exp_b', 'fbg', FBG_SO3,
       'b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))\n    k = hat(v)',
       'b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / ths)\n    k = hat(v)',
       FBG_SHAPE_TESTS, 'Rodrigues second-order coefficient (1 - cos) / th'),
    _m('fbg_shape.tangent_column_sign', 'fbg', FBG_SO3,
       'return np.column_stack([a * y + b * x * z, -a * x + b * y * z, 1.0 + b * (z * z - th2)])',
       'return np.column_stack([a * y + b * x * z, a * x + b * y * z, 1.0 + b * (z * z - th2)])',
       FBG_SHAPE_TESTS, 'tangent of the exponential map: second component sign'),
    _m('fbg_shape.quat_half_angle', 'fbg', FBG_SO3,
       'half = 0.5 * th', 'half = th', FBG_SHAPE_TESTS, 'quaternion of a rotation vector with the full angle'),
    # ------------------------------------------------------------------------------------------------ motion
    _m('live_update.no_restart_on_earlier_time', 'motion', LIVE_UPDATE,
       'if self._t is None or t < self._t or t - self._t >= self.period_s - 1e-9:',
       'if self._t is None or t - self._t >= self.period_s - 1e-9:', LIVE_TESTS,
       'an episode starting earlier in time reuses the old prediction'),
    _m('live_update.frame_late', 'motion', LIVE_UPDATE,
       'if self._t is None or t < self._t or t - self._t >= self.period_s - 1e-9:',
       'if self._t is None or t < self._t or t - self._t > self.period_s + 1e-9:', LIVE_TESTS,
       'frames one control step late (every period + dt)'),
    _m('live_update.displace_compounds', 'motion', LIVE_UPDATE,
       'self._points = self.predictor.displace(field, self.rest)',
       'self._points = self.predictor.displace(field, self._points)', LIVE_TESTS,
       'prediction applied to the last prediction, not the preoperative tree'),
    _m('live_update.reset_keeps_prediction', 'motion', LIVE_UPDATE,
       '        self._t = None\n        self._points = self.rest\n\n    def __call__',
       '        self._points = self.rest\n\n    def __call__', LIVE_TESTS,
       'reset does not force a new frame'),
    _m('live_update.period', 'motion', LIVE_UPDATE,
       'self.period_s = 1.0 / update_hz', 'self.period_s = 0.5 / update_hz', LIVE_TESTS,
       'frames at twice the rate'),
]
