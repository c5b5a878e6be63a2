# Neural NMPC, the 4 m/s profile (references from 4 m/s; the `nmpc:` section of a mission YAML;
# schema: colpred_daemon/control/config.py). config/nmpc_fast.yaml with two changes, tuned on
# corridor seeds 1000-1079 at 4 m/s under `d455` sensing (docs/benchmarks.md "The 4 m/s profile"):
#   range_limit 0.6 -> 0.8 (horizon points judged up to 4 m deep instead of 3 m): at 4 m/s the
#     network's view of a pillar 3-4 m ahead is what leaves time to go round it;
#   horizon_m 3.5 -> 4.5 (1.1 s at 4 m/s instead of 0.9 s): the plan reaches that far.
# Each alone, on those 80 seeds: 75/80 and 58/80; together 79/80 (the fast profile 70/80).
# Fly it with the D455 preprocessing, as config/nmpc_fast.yaml.
# Everything else, the `guidance:` section included, is config/nmpc_fast.yaml's (`extends:` reads
# it first, then these keys over its sections; tools.sim --nmpc, tools.bench nmpc). A mission file
# has no `extends:`: its `nmpc:` section is nmpc_fast.yaml's with these two keys changed.
extends: nmpc_fast.yaml
nmpc:
  horizon_m: 4.5               # 4 m/s profile (nmpc_fast.yaml: 3.5): 1.1 s at 4 m/s
  range_limit: 0.8             # 4 m/s profile (nmpc_fast.yaml: 0.6): points deeper than 0.8 d_max (4 m) judged at that depth
