"""Every EVERY steps of one episode (shipped policy, retry-search-short): where the tip is, omega, action, insertion,
retries, push. python trace.py heart|liver[:GROWTH_SEED] CONDITION EPISODE [EVERY] [seek]
(no growth seed: Table I's tree and 100-episode spec; seek: the omega-seeking driver of seek.py)"""
import sys

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import policy_action
from nav_policy.evaluation_cli import load_policy

SHIPPED = 'ros_ws/src/nav_policy/nav_policy/models/sac_policy.zip'
cell, condition, e = sys.argv[1], sys.argv[2], int(sys.argv[3])
anatomy, _, gs = cell.partition(':')
gs = int(gs or 0)
every = int(sys.argv[4]) if len(sys.argv) > 4 else 10
if len(sys.argv) > 5 and sys.argv[5] == "seek":
    import seek

    import nav_policy.core.env as envmod
    envmod.InsertionDriver = seek.SeekDriver
policy = load_policy(SHIPPED)
if gs == 0:     # Table I's tree and episodes
    spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=100, seed=0)
else:           # a validation tree's (scripts/validation_eval.py)
    spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=20, seed=0, anatomy_seed=gs)
env = GuidewireNavEnv(build_scenarios(spec), EnvConfig.with_driver('retry-search-short'))
obs, info = env.reset(seed=int(episode_seeds(spec)[e]))
judge = env._judge
print(f'target {env.episode.target}, path {judge.path_length_mm:.1f} mm, limit {judge.time_limit_s:.2f} s, '
      f'branches {judge.path}')
done, k = False, 0
while not done:
    a = policy_action(policy, obs, True)
    obs, _, term, trunc, info = env.step(a)
    done, k = term or trunc, k + 1
    ob = env._last
    st = env.episode.sim.state
    if k % every == 0 or done:
        print(f"t={info['elapsed_s']:5.2f} s_tip={ob.s_tip_mm:6.1f} past={ob.past_junction_diameters:+.2f} "
              f"wrong={info['wrong_branch_diameters']:+.2f} "
              f"j={ob.next_junction} om={ob.omega:+.2f} a={float(a[0]):+.2f} v={info['insertion_mm_s']:+5.1f} "
              f"ret={info['retries']} dcl={ob.distance_to_centerline_mm:.2f} F={st.proximal_force_n * 1000:5.0f}mN "
              f"rot={st.rotation_rad:+.2f}")
print(info['outcome'], info['reason'])
