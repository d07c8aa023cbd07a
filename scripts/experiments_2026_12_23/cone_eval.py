"""validation cells with friction_cone on (cone) or off (sep): python cone_eval.py cone|sep CONDITION CELLS [IDX,...]"""
import json, sys, time
import numpy as np
import nav_policy.core.scenarios as scen_mod
from guidewire_sim.core.rod import SolverConfig
from guidewire_sim.core.simulator import Simulator
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import run_policy_episode
from nav_policy.evaluation_cli import load_policy

mode, cond, cells = sys.argv[1], sys.argv[2], sys.argv[3]
idx = [int(i) for i in sys.argv[4].split(',')] if len(sys.argv) > 4 else None
cone = mode == 'cone'
class PatchedSim(Simulator):
    def __init__(self, *a, **k):
        k['solver'] = SolverConfig(friction_cone=cone)
        super().__init__(*a, **k)
scen_mod.Simulator = PatchedSim
policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
cfg = EnvConfig.with_driver('retry-search-short')
out = {'mode': mode, 'condition': cond}
total = 0
t0 = time.time()
for cell in cells.split(','):
    a, s = cell.split(':')
    spec = EvalSpec(anatomy=a, condition=cond, episodes=20, seed=0, anatomy_seed=int(s))
    sc = build_scenarios(spec)
    env = GuidewireNavEnv(sc, cfg)
    res = []
    for k, sd in enumerate(episode_seeds(spec)):
        if idx is not None and k not in idx:
            continue
        r = run_policy_episode(env, policy, seed=int(sd))
        res.append((k, r['target'], r['outcome'], round(r['time_s'], 2)))
    out[cell] = res
    total += sum(r[2] == 'success' for r in res)
out['successes'] = total
out['wall_s'] = round(time.time() - t0, 1)
print(json.dumps(out))
