"""Measured random-action baseline as `gwnav policy table --random-episodes N` computes it (RandomPolicy(seed),
the static cell's episodes): python random_base.py DRIVER ANATOMY [EPISODES]"""
import json
import sys
import time

from nav_policy.core.env import EnvConfig
from nav_policy.core.evaluation import EvalSpec, RandomPolicy, evaluate

driver, anatomy = sys.argv[1], sys.argv[2]
n = int(sys.argv[3]) if len(sys.argv) > 3 else 100
t0 = time.time()
res = evaluate(RandomPolicy(0), EvalSpec(anatomy, 'static', n, 0), EnvConfig.with_driver(driver))
print(json.dumps({'driver': driver, 'anatomy': anatomy, 'episodes': n, 'success_rate': res['success_rate'],
                  'ci95': res['success_ci95'], 'outcomes': res['outcomes'], 'wall_s': round(time.time() - t0)}))
