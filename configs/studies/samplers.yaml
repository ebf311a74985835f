name: samplers
description: >
  Independent vs stratified vs Owen-scrambled Sobol samples on the Cornell box, path tracing
  (samplers_direct.yaml: the same for direct lighting): MSE against spp with 95% intervals, fitted convergence rates
  and the time to reach given relMSE. The reference is rendered with independent samples.
scene: ../scenes/cornell_box.yaml
resolution: [64, 64]
reference: {spp: 32768, integrator: {type: path, max_depth: 8, estimator: mis_power}}  # (cached after the first run)
seeds: 4
spp: [1, 4, 16, 64, 256, 1024]
metrics: [mse, relmse, mse_robust, relmse_robust]
targets: [0.1, 0.01, 0.001]
settings:
  - {label: "path independent", sampler: independent, integrator: {type: path, max_depth: 8, estimator: mis_power}}
  - {label: "path stratified",  sampler: stratified,  integrator: {type: path, max_depth: 8, estimator: mis_power}}
  - {label: "path sobol",       sampler: sobol,       integrator: {type: path, max_depth: 8, estimator: mis_power}}
out: outputs/studies/samplers
