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

PHYSICS_TESTS = (_GS_TEST + 'test_physics.py', _GS_TEST + 'test_friction.py')
EPISODE_TESTS = (_GS_TEST + 'test_episode_judge.py',
                 'tests/test_guidewire_sim_node.py::test_episode_judge_outcomes_on_ybif')
OBSERVATION_TESTS = (_NP_TEST + 'test_observation.py', _NP_TEST + 'test_observation_switch.py')
DRR_TESTS = (_GS_TEST + 'test_drr.py', _GS_TEST + 'test_attenuation.py')
CARM_TESTS = (_GS_TEST + 'test_carm.py',)
FBG_TESTS = (_GS_TEST + 'test_fbg_sensor.py',)
FBG_SHAPE_TESTS = (_FBG_TEST + 'test_reconstruction.py', _FBG_TEST + 'test_evaluation.py')
LIVE_TESTS = (_FM_TEST + 'test_live_update.py',)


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
    # ------------------------------------------------------------------------------------------------ episode
    _m('episode.wrong_branch_radius', 'episode', EPISODE,
       'diameter = 2.0 * float(self._radius[wrong][0])',
       'diameter = float(self._radius[wrong][0])',
       EPISODE_TESTS, 'issue 42: the failure distance a radius instead of a diameter'),
    # -------------------------------------------------------------------------------------------- observation
    _m('observation.switch_half_diameter', 'observation', OBSERVATION,
       'while k < njunc and s_tip > path.junction_arc_mm[k] + path.junctions[k].diameter_mm:',
       'while k < njunc and s_tip > path.junction_arc_mm[k] + 0.5 * path.junctions[k].diameter_mm:',
       OBSERVATION_TESTS, 'issue 42: the switch to the next bifurcation at 0.5 diameters'),
    # ------------------------------------------------------------------------------------------------ imaging
    _m('drr.water_offset_dropped', 'imaging', DRR,
       'np.clip(1.0 + np.asarray(hu, np.float32) / 1000.0, 0.0, None)',
       'np.clip(np.asarray(hu, np.float32) / 1000.0, 0.0, None)',
       DRR_TESTS, 'issue 42: CT attenuation without the water offset'),
]
