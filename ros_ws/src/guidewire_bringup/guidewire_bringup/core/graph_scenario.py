"""Which nodes the graph of a scenario runs, with which parameters and remaps (no ROS: plain data).

A scenario's defaults are one ROS 2 parameter file per named anatomy (``guidewire_bringup/config/<name>.yaml``;
a ``guidewire-anatomy/1`` file takes the Y's and its own path). :func:`plan_graph` applies the run's options:

==================  ===========================================================================================
option              effect
==================  ===========================================================================================
``condition``       ``static``: no vessel motion; ``dynamic``: the scene's motion, the controller keeps the
                    preoperative centerlines; ``dynamic-update``: the motion, and the controller's centerlines
                    follow it (predicted by the motion network where one exists: the liver; else the truth)
``shape``           ``fbg``: the controller sees ``fbg_shape_node``'s reconstruction (default); ``truth``:
                    remap ``guidewire/tip_shape:=guidewire/shape_truth`` (no shape node)
``centerlines``     ``predicted``: ``fluoro_motion_node``'s; ``truth``: remap to ``vessels/centerlines_truth``;
                    ``rest``: remap to a topic nobody publishes (the preoperative tree stays in use)
``fbg_sensor``      the fibre: ``fbg-array`` (a 7-core array, 4 mm gratings every 5 mm), ``ofdr`` (distributed
                    sensing) or ``legacy-dense`` (1 mm gratings every 1 mm, none on the market): the simulator's
                    ``fbg_sensor`` and ``fbg_shape_node``'s ``sensor`` together (None: the scenario file's)
``fbg_reconstruction``  ``fbg_shape_node``'s ``reconstruction``: ``mechanics`` or ``interpolation`` (None: the
                    scenario file's); its ``wire`` is the simulator's (a file's: chosen by its root diameter)
``biplane``         with predicted centerlines: a second C-arm (``carm_b_sim_node``: ``carm_sim_node`` at LAO
                    ``BIPLANE_LAO_DEG``, remapped to ``fluoro_b/*``) and the shipped biplane network in
                    ``fluoro_motion_node`` (``model_biplane``)
==================  ===========================================================================================

Nodes start in :data:`START_ORDER`: every consumer first, the simulator (the clock's source) last, so the first
episode does not run while the controller is still loading its policy.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

CONFIG_DIR = Path(__file__).resolve().parents[1] / 'config'
NAMED = ('ybif', 'heart', 'liver')
CONDITIONS = ('static', 'dynamic', 'dynamic-update')
SHAPES = ('fbg', 'truth')
CENTERLINES = ('predicted', 'truth', 'rest')
#: guidewire_sim.core.sensors.models.SENSORS and fbg_shape.core.reconstruct.METHODS (a test keeps them equal;
#: not imported: planning a graph loads neither package)
FBG_SENSORS = ('fbg-array', 'ofdr', 'legacy-dense')
FBG_RECONSTRUCTIONS = ('interpolation', 'mechanics')
#: anatomies with a motion network (the shipped one: the liver's lateral view)
PREDICTED_CENTERLINES = ('liver',)
START_ORDER = ('fluoro_motion_node', 'fbg_shape_node', 'carm_sim_node', 'carm_b_sim_node', 'nav_policy_node',
               'guidewire_sim_node')
#: nodes a scenario file need not name (they are made from another node's parameters)
DERIVED_NODES = ('carm_b_sim_node',)
EXECUTABLES = {**{n: n for n in START_ORDER}, 'carm_b_sim_node': 'carm_sim_node'}
#: the second C-arm of a biplane run: frontal (AP), the view the lateral one cannot replace
BIPLANE_LAO_DEG = 0.0
BIPLANE_TOPICS = ('fluoro/image', 'fluoro/camera_info', 'fluoro/extrinsics')
UNPUBLISHED_CENTERLINES = 'vessels/centerlines_preoperative_only'
#: with predicted centerlines the controller holds the wire when the newest is older than this (s of sim time;
#: 7.5 frame periods at 15 Hz)
PREDICTED_CENTERLINES_MAX_AGE_S = 0.5
#: parameters that name the anatomy in each node
ANATOMY_PARAMS = {'guidewire_sim_node': 'anatomy', 'carm_sim_node': 'anatomy', 'fluoro_motion_node': 'anatomy',
                  'nav_policy_node': 'anatomy'}
SEED_PARAMS = {'guidewire_sim_node': ('seed',), 'carm_sim_node': ('seed',), 'fluoro_motion_node': ('seed',),
               'nav_policy_node': ('anatomy_seed', 'seed')}


class ScenarioError(ValueError):
    """Options that do not make a graph (the text says why)."""


@dataclass(frozen=True)
class GraphOptions:
    anatomy: str = 'liver'
    condition: str = 'dynamic-update'
    shape: str = 'fbg'
    centerlines: str | None = None      #: None: predicted where a motion network exists, else truth / rest
    rate_factor: float = 1.0
    #: the simulator's ``max_catch_up_steps``: steps a late timer tick may add to keep sim time to the wall clock
    catch_up_steps: int = 0
    #: the simulator's ``max_catch_up_backlog``: wall seconds of late steps the catch-up may owe
    catch_up_backlog_s: float = 0.5
    seed: int = 0
    policy: str | None = None
    driver: str | None = None
    biplane: bool = False
    fbg_sensor: str | None = None           #: None: the scenario file's
    fbg_reconstruction: str | None = None   #: None: the scenario file's

    def __post_init__(self) -> None:
        if self.fbg_sensor is not None and self.fbg_sensor not in FBG_SENSORS:
            raise ScenarioError(f'fbg sensor must be one of {FBG_SENSORS}, got {self.fbg_sensor!r}')
        if self.fbg_reconstruction is not None and self.fbg_reconstruction not in FBG_RECONSTRUCTIONS:
            raise ScenarioError(f'fbg reconstruction must be one of {FBG_RECONSTRUCTIONS}, '
                                f'got {self.fbg_reconstruction!r}')
        if self.condition not in CONDITIONS:
            raise ScenarioError(f'condition must be one of {CONDITIONS}, got {self.condition!r}')
        if self.shape not in SHAPES:
            raise ScenarioError(f'shape must be one of {SHAPES}, got {self.shape!r}')
        if self.centerlines is not None and self.centerlines not in CENTERLINES:
            raise ScenarioError(f'centerlines must be one of {CENTERLINES}, got {self.centerlines!r}')
        if not (math.isfinite(self.rate_factor) and 0.01 <= self.rate_factor <= 100.0):
            raise ScenarioError(f'rate factor must be in [0.01, 100], got {self.rate_factor}')
        if not (isinstance(self.catch_up_steps, int) and 0 <= self.catch_up_steps <= 100):
            raise ScenarioError(f'catch-up steps must be an integer in [0, 100], got {self.catch_up_steps}')
        if not (math.isfinite(self.catch_up_backlog_s) and 0.0 <= self.catch_up_backlog_s <= 10.0):
            raise ScenarioError(f'catch-up backlog must be in [0, 10] s, got {self.catch_up_backlog_s}')
        if not 0 <= self.seed < 2 ** 31:
            raise ScenarioError(f'seed must be in [0, 2^31), got {self.seed}')
        if self.anatomy not in NAMED and not self.anatomy.endswith('.json'):
            raise ScenarioError(f'anatomy must be one of {NAMED} or a guidewire-anatomy/1 .json file, '
                                f'got {self.anatomy!r}')
        if self.anatomy.endswith('.json') and not Path(self.anatomy).is_file():
            raise ScenarioError(f'anatomy file {self.anatomy} does not exist')

    @property
    def resolved_centerlines(self) -> str:
        if self.centerlines is not None:
            return self.centerlines
        if self.condition != 'dynamic-update':
            return 'rest'
        return 'predicted' if self.anatomy in PREDICTED_CENTERLINES else 'truth'


@dataclass
class GraphPlan:
    """What to start: per node its parameters and remaps, in start order."""

    options: GraphOptions
    motion: str
    centerlines: str
    params: dict[str, dict] = field(default_factory=dict)
    remaps: dict[str, list[tuple[str, str]]] = field(default_factory=dict)

    @property
    def nodes(self) -> list[str]:
        return [n for n in START_ORDER if n in self.params]

    def params_file(self) -> dict:
        """The ROS 2 parameter file of the run (``node: {ros__parameters: ...}``)."""
        return {n: {'ros__parameters': self.params[n]} for n in self.nodes}

    def command(self, node: str, bindir: Path, params_path: Path) -> list[str]:
        cmd = [str(bindir / EXECUTABLES[node]), '--ros-args', '--params-file', str(params_path)]
        for a, b in self.remaps.get(node, []):
            cmd += ['-r', f'{a}:={b}']
        return cmd


def shipped_biplane_model() -> Path:
    """fluoro_motion's shipped biplane weights (found without importing torch)."""
    import importlib.util
    spec = importlib.util.find_spec('fluoro_motion')
    return Path(list(spec.submodule_search_locations)[0]) / 'models' / 'motion_net_biplane.pt'


def scenario_defaults(anatomy: str) -> dict[str, dict]:
    """``{node: parameters}`` of the scenario file (a JSON anatomy takes the Y's file with its own path)."""
    name = anatomy if anatomy in NAMED else 'ybif'
    path = CONFIG_DIR / f'{name}.yaml'
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ScenarioError(f'cannot read the scenario file {path}: {exc}') from exc
    if not isinstance(data, dict) or not all(isinstance(v, dict) and 'ros__parameters' in v for v in data.values()):
        raise ScenarioError(f'{path} is not a ROS 2 parameter file (node: ros__parameters: ...)')
    return {node: dict(v['ros__parameters']) for node, v in data.items()}


def _file_wire(path: str, wire: str) -> str:
    """The wire the simulator takes for a ``guidewire-anatomy/1`` file (``wire`` 'auto': by the root's diameter),
    which ``fbg_shape_node``'s mechanics model must know."""
    from guidewire_sim.core.scenes import build_tree, choose_wire
    try:
        return choose_wire(path, build_tree(path) if wire in ('auto', '', None) else None, wire)[0]
    except (OSError, ValueError, KeyError) as exc:
        raise ScenarioError(f'cannot choose the wire of {path}: {exc}') from exc


def plan_graph(options: GraphOptions) -> GraphPlan:
    """The nodes, parameters and remaps of a run (module docstring)."""
    defaults = copy.deepcopy(scenario_defaults(options.anatomy))
    missing = [n for n in START_ORDER if n not in defaults and n not in DERIVED_NODES]
    if missing:
        raise ScenarioError(f'the scenario file lacks the nodes {missing}')
    scene_motion = defaults['guidewire_sim_node'].get('motion', 'none')
    motion = 'none' if options.condition == 'static' else scene_motion
    if options.anatomy.endswith('.json') and options.condition != 'static':
        raise ScenarioError('a guidewire-anatomy/1 file has no motion model: use --condition static')
    centerlines = options.resolved_centerlines
    if (centerlines == 'predicted' and options.anatomy not in PREDICTED_CENTERLINES
            and options.condition == 'dynamic-update'):
        raise ScenarioError(f'no motion network for the motion of {options.anatomy!r} (the shipped one is the '
                            f'liver\'s breathing): use --centerlines truth or rest')
    if options.biplane and centerlines != 'predicted':
        raise ScenarioError('--biplane feeds the motion network: it needs predicted centerlines')
    plan = GraphPlan(options, motion, centerlines)
    for node in START_ORDER:
        if node in DERIVED_NODES:
            continue
        p = defaults[node]
        if node in ANATOMY_PARAMS:
            p[ANATOMY_PARAMS[node]] = options.anatomy
        for key in SEED_PARAMS.get(node, ()):
            p[key] = int(options.seed)
        if 'motion' in p:
            p['motion'] = motion
        plan.params[node] = p
    plan.params['guidewire_sim_node']['rate_factor'] = float(options.rate_factor)
    plan.params['guidewire_sim_node']['max_catch_up_steps'] = int(options.catch_up_steps)
    plan.params['guidewire_sim_node']['max_catch_up_backlog'] = float(options.catch_up_backlog_s)
    sim, shape = plan.params['guidewire_sim_node'], plan.params['fbg_shape_node']
    if options.fbg_sensor is not None:
        sim['fbg_sensor'] = shape['sensor'] = options.fbg_sensor
    if options.fbg_reconstruction is not None:
        shape['reconstruction'] = options.fbg_reconstruction
    if options.anatomy.endswith('.json') and options.shape == 'fbg':     # (no shape node with the true shape)
        shape['wire'] = _file_wire(options.anatomy, sim.get('wire', 'auto'))
    # the shape node's calibration must be the fibre the simulator measures with
    if sim.get('fbg_sensor', 'legacy-dense') != shape.get('sensor', 'legacy-dense'):
        raise ScenarioError(f"the scenario file's guidewire_sim_node fbg_sensor ({sim.get('fbg_sensor')}) and "
                            f"fbg_shape_node sensor ({shape.get('sensor')}) differ")
    if options.policy:
        plan.params['nav_policy_node']['policy'] = options.policy
    if options.driver:
        plan.params['nav_policy_node']['driver'] = options.driver
    nav = plan.remaps.setdefault('nav_policy_node', [])
    if options.shape == 'truth':
        nav.append(('guidewire/tip_shape', 'guidewire/shape_truth'))
        del plan.params['fbg_shape_node']
    if centerlines == 'truth':
        nav.append(('vessels/centerlines', 'vessels/centerlines_truth'))
    elif centerlines == 'rest':
        nav.append(('vessels/centerlines', UNPUBLISHED_CENTERLINES))
    if centerlines != 'predicted':
        del plan.params['fluoro_motion_node']
    else:   # frames come at the C-arm's rate: older centerlines mean the motion node stopped
        plan.params['nav_policy_node']['max_centerlines_age'] = PREDICTED_CENTERLINES_MAX_AGE_S
    if options.biplane:
        second = dict(plan.params['carm_sim_node'], lao_deg=BIPLANE_LAO_DEG,
                      noise_seed=int(plan.params['carm_sim_node'].get('noise_seed', 0)) + 1)
        plan.params['carm_b_sim_node'] = second
        plan.remaps['carm_b_sim_node'] = [('__node', 'carm_b_sim_node')] + [
            (t, t.replace('fluoro/', 'fluoro_b/')) for t in BIPLANE_TOPICS]
        plan.params['fluoro_motion_node']['model_biplane'] = str(shipped_biplane_model())
    return plan
