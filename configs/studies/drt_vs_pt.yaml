name: drt_vs_pt
description: >
  Distribution ray tracing (the notes' Algorithm 1, branching N at every vertex, truncated at
  max_depth) against path tracing with Russian roulette, at equal time. rays_per_sample in the
  table shows DRT's N^m cost growth with depth.
scene: ../scenes/cornell_box.yaml
resolution: [48, 48]
reference: {spp: 4096, integrator: {type: path, max_depth: -1, rr: throughput, estimator: mis_power}}
seeds: 3
time_budget: [1.0, 4.0]
metrics: [mse, relmse, psnr]
settings:
  - {label: "DRT N=1 d=3", integrator: {type: distribution, branching: 1, max_depth: 3}}
  - {label: "DRT N=2 d=3", integrator: {type: distribution, branching: 2, max_depth: 3}}
  - {label: "DRT N=4 d=3", integrator: {type: distribution, branching: 4, max_depth: 3}}
  - {label: "DRT N=8 d=3", integrator: {type: distribution, branching: 8, max_depth: 3}}
  - {label: "DRT N=2 d=1", integrator: {type: distribution, branching: 2, max_depth: 1}}
  - {label: "DRT N=2 d=2", integrator: {type: distribution, branching: 2, max_depth: 2}}
  - {label: "DRT N=2 d=4", integrator: {type: distribution, branching: 2, max_depth: 4}}
  - {label: "DRT N=2 d=5", integrator: {type: distribution, branching: 2, max_depth: 5}}
  - {label: "PT RR",       integrator: {type: path, max_depth: -1, rr: throughput, rr_depth: 3, estimator: mis_power}}
out: outputs/studies/drt_vs_pt
