"""Where does the wire touch the wall while a caught tip stalls? python stall_trace.py anatomy seed cond idx"""
import sys
import numpy as np
from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import policy_action
from nav_policy.evaluation_cli import load_policy

anat, aseed, cond, idx = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
policy = load_policy('ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip')
spec = EvalSpec(anatomy=anat, condition=cond, episodes=20, seed=0, anatomy_seed=aseed)
sc = build_scenarios(spec)
env = GuidewireNavEnv(sc, EnvConfig.with_driver('retry-search-short'))
obs, info = env.reset(seed=int(episode_seeds(spec)[idx]))
sim = env.episode.sim
tree = sim.tree
segs = tree.segments()
done = False
k = 0
hist = []
while not done:
    a = policy_action(policy, obs, True)
    obs, r, term, trunc, info = env.step(a)
    done = term or trunc
    ob = env._last
    hist.append((sim.time_s, ob.s_tip_mm, ob.past_junction_diameters, ob.next_junction, ob.omega, float(a[0]),
                 env._driver.retries))
    k += 1
    if k % 50 == 0 or done:
        rod = sim.rod
        N = rod.normal_force
        s = rod.disc.s
        tip_s = s[-1]
        contact = np.nonzero(N > 1e-4)[0]
        desc = []
        for i in contact[::-1][:8]:
            sg = rod.seg[i]
            desc.append(f'{tip_s - s[i]:.1f}mm:N{N[i]*1000:.0f}mN:b{int(segs["branch"][sg])}/{int(segs["index"][sg])}:sd{rod.sd[i]:+.3f}')
        t, st, past, nj, om, act, ret = hist[-1]
        print(f't={t:5.2f} s_tip={st:6.1f} past={past:+.2f} j={nj} om={om:+.2f} a={act:+.2f} retries={ret} '
              f'push={sim.state.proximal_force_n if hasattr(sim.state,"proximal_force_n") else float("nan"):.3f} | ' + ' '.join(desc))
print(info['outcome'], info['reason'])
