name: samplers_direct
description: >
  Independent vs stratified vs Owen-scrambled Sobol samples on the Cornell box, direct lighting
  with MIS (Mitsuba's `direct` integrator's expected image; samplers.yaml: path tracing): MSE
  against spp with 95% intervals, fitted convergence rates and the time to reach given relMSE. The reference is rendered with independent samples.
scene: ../scenes/cornell_box.yaml
resolution: [64, 64]
reference: {spp: 65536, integrator: {type: direct, estimator: mis_power}}  # Sobol at 1024 spp reaches 8192 spp of independent noise
seeds: 4
spp: [1, 4, 16, 64, 256, 1024]
metrics: [mse, relmse, mse_robust, relmse_robust]
targets: [0.1, 0.01, 0.001]
settings:
  - {label: "direct independent", sampler: independent, integrator: {type: direct, estimator: mis_power}}
  - {label: "direct stratified",  sampler: stratified,  integrator: {type: direct, estimator: mis_power}}
  - {label: "direct sobol",       sampler: sobol,       integrator: {type: direct, estimator: mis_power}}
out: outputs/studies/samplers_direct
