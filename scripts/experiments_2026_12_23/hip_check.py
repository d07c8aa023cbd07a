import sys
import numpy as np
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import policy_action
from nav_policy.evaluation_cli import load_policy
policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
spec = EvalSpec(anatomy='heart', condition='static', episodes=20, seed=0, anatomy_seed=2)
sc = build_scenarios(spec)
env = GuidewireNavEnv(sc, EnvConfig.with_driver('retry-search-short'))
obs, info = env.reset(seed=int(episode_seeds(spec)[3]))
sim = env.episode.sim
tree = sim.tree
B = {b.id: b for b in tree.branches}
J = B[3].points[0]
dp = B[1].points[-1] - B[1].points[-4]; dp /= np.linalg.norm(dp)
dc = B[3].points[3] - B[3].points[0]; dc /= np.linalg.norm(dc)
turn = dc - (dc @ dp) * dp; turn /= np.linalg.norm(turn)
segs = tree.segments()
done = False; k = 0
while not done:
    a = policy_action(policy, obs, True)
    obs, r, term, trunc, info = env.step(a)
    done = term or trunc; k += 1
    if k % 50 == 0 and sim.time_s > 4.4:
        rod = sim.rod
        for i in np.nonzero(rod.normal_force > 1e-3)[0][::-1][:4]:
            p = rod.x[i]
            v = p - J
            along = v @ dp
            perp = v - along * dp
            side = perp @ turn / max(np.linalg.norm(perp), 1e-9)
            sg = rod.seg[i]
            print(f't={sim.time_s:5.2f} node {rod.disc.s[-1]-rod.disc.s[i]:4.1f} mm from tip: b{int(segs["branch"][sg])}/{int(segs["index"][sg])} '
                  f'N={rod.normal_force[i]*1000:3.0f} mN, along parent axis from J {along:+5.2f} mm, '
                  f'off axis {np.linalg.norm(perp):4.2f} mm, toward turn cos {side:+.2f}, outward normal . turn {rod.nrm[i] @ turn:+.2f}')
print(info['outcome'])
