name: cornell_estimators
description: Uniform, cosine, BRDF, light sampling and MIS (balance, power) in the path tracer.
scene: ../scenes/cornell_box.yaml
resolution: [64, 64]
reference: {spp: 4096, integrator: {type: path, max_depth: 8, estimator: mis_power}}
seeds: 3
spp: [1, 4, 16, 64]
metrics: [mse, relmse, psnr, ssim]
settings:
  - {label: uniform,     integrator: {type: path, max_depth: 8, estimator: uniform}}
  - {label: cosine,      integrator: {type: path, max_depth: 8, estimator: cosine}}
  - {label: bsdf,        integrator: {type: path, max_depth: 8, estimator: bsdf}}
  - {label: light,       integrator: {type: path, max_depth: 8, estimator: light}}
  - {label: mis_balance, integrator: {type: path, max_depth: 8, estimator: mis_balance}}
  - {label: mis_power,   integrator: {type: path, max_depth: 8, estimator: mis_power}}
out: outputs/studies/cornell_estimators
