name: user_plugins
description: >
  A user-defined heuristic (sqrt) and BSDF (diffuse_uniform, sampled uniformly) from
  configs/plugins/user_plugins.py, compared with the built-in balance and power heuristics.
plugins: [../plugins/user_plugins.py]
scene: ../scenes/plane_user_plugins.yaml
resolution: [32, 32]
reference: {spp: 2048, integrator: {type: direct, estimator: mis_power}}
seeds: 3
spp: [4, 16, 64]
metrics: [mse, relmse]
settings:
  - {label: bsdf,        integrator: {type: direct, estimator: bsdf}}
  - {label: mis_balance, integrator: {type: direct, estimator: mis_balance}}
  - {label: mis_power,   integrator: {type: direct, estimator: mis_power}}
  - {label: mis_sqrt,    integrator: {type: direct, estimator: mis_sqrt}}
  - {label: sqrt_area,   integrator: {type: direct, estimator: {preset: mis, heuristic: sqrt, light: area}}}
out: outputs/studies/user_plugins
