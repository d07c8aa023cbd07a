"""retry-search-short with both test wires' distal soft segment at another Young's modulus (MPa; 6000 is theirs):
python wire_eval.py SOFT_E_MPA CONDITION CELLS [IDX,...|-]"""
import sys
from dataclasses import replace

from common import parse_idx, run_cells

import nav_policy.core.evaluation as evaluation
from nav_policy.core.env import EnvConfig

soft_e = float(sys.argv[1])
for name in list(evaluation.WIRES):
    evaluation.WIRES[name] = replace(evaluation.WIRES[name], soft_young_modulus_mpa=soft_e)
run_cells(EnvConfig.with_driver('retry-search-short'), sys.argv[2], sys.argv[3],
          parse_idx(sys.argv[4] if len(sys.argv) > 4 else None), soft_e_mpa=soft_e)
