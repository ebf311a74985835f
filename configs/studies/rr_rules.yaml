name: rr_rules
description: Russian roulette by surface albedo (the notes' rule) vs by throughput (pbrt/Mitsuba).
scene: ../scenes/cornell_box.yaml
resolution: [64, 64]
reference: {spp: 4096, integrator: {type: path, max_depth: -1, rr: throughput, estimator: mis_power}}
seeds: 3
spp: [4, 16, 64]
metrics: [mse, relmse, psnr]
settings:
  - {label: "albedo rr_depth=0",     integrator: {type: path, max_depth: -1, rr: albedo, rr_depth: 0, estimator: mis_power}}
  - {label: "albedo rr_depth=3",     integrator: {type: path, max_depth: -1, rr: albedo, rr_depth: 3, estimator: mis_power}}
  - {label: "throughput rr_depth=0", integrator: {type: path, max_depth: -1, rr: throughput, rr_depth: 0, estimator: mis_power}}
  - {label: "throughput rr_depth=3", integrator: {type: path, max_depth: -1, rr: throughput, rr_depth: 3, estimator: mis_power}}
  - {label: "no RR, max_depth 16",   integrator: {type: path, max_depth: 16, rr: none, estimator: mis_power}}
out: outputs/studies/rr_rules
