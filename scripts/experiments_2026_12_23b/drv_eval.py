"""retry-search-short with DriverConfig overrides (JSON):
python drv_eval.py '{"retry_short_from_diameters": 0.3}' CONDITION CELLS [IDX,...|-]"""
import json
import sys
from dataclasses import replace

from common import parse_idx, run_cells

from nav_policy.core.env import EnvConfig

over = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(sys.argv[1]).items()}
cfg = EnvConfig.with_driver('retry-search-short')
cfg = replace(cfg, driver=replace(cfg.driver, **over))
run_cells(cfg, sys.argv[2], sys.argv[3], parse_idx(sys.argv[4] if len(sys.argv) > 4 else None), over=over)
