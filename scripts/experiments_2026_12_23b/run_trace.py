"""Every 0.25 s of one validation episode (shipped policy, retry-search-short): where the tip is, omega, action,
insertion, retries. python run_trace.py ANATOMY GROWTH_SEED CONDITION EPISODE"""
import sys

from common import SHIPPED

from nav_policy.core.env import EnvConfig, GuidewireNavEnv
from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
from nav_policy.core.training import policy_action
from nav_policy.evaluation_cli import load_policy

anatomy, growth_seed, condition, episode = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
policy = load_policy(SHIPPED)
spec = EvalSpec(anatomy=anatomy, condition=condition, episodes=20, seed=0, anatomy_seed=growth_seed)
env = GuidewireNavEnv(build_scenarios(spec), EnvConfig.with_driver('retry-search-short'))
obs, info = env.reset(seed=int(episode_seeds(spec)[episode]))
print(f'target {env.episode.target}, path {env._judge.path_length_mm:.1f} mm, limit {env._judge.time_limit_s:.2f} s')
done, k = False, 0
while not done:
    a = policy_action(policy, obs, True)
    obs, _, term, trunc, info = env.step(a)
    done, k = term or trunc, k + 1
    ob = env._last
    if k % 25 == 0 or done:
        print(f"t={info['elapsed_s']:5.2f} s_tip={ob.s_tip_mm:6.1f} past={ob.past_junction_diameters:+.2f} "
              f"j={ob.next_junction} omega={ob.omega:+.2f} a={float(a[0]):+.2f} v={info['insertion_mm_s']:+.1f} "
              f"retries={info['retries']} to_centerline={ob.distance_to_centerline_mm:.2f}")
print(info['outcome'], info['reason'])
