name: user_heuristic
description: >
  A heuristic defined in a user's Python file (configs/studies/my_weights.py), named
  `module:function`, against the built-in balance and power heuristics on the Veach scene.
scene: ../scenes/veach_mis.yaml
resolution: [128, 80]
reference: {spp: 2048, integrator: {type: direct, estimator: mis_power}}
seeds: 3
spp: [4, 16, 64]
metrics: [mse, relmse]
settings:
  - {label: balance, integrator: {type: direct, estimator: mis_balance}}
  - {label: power,   integrator: {type: direct, estimator: mis_power}}
  - {label: cubic,   integrator: {type: direct, estimator: {preset: mis, heuristic: "my_weights:cubic"}}}
out: outputs/studies/user_heuristic
