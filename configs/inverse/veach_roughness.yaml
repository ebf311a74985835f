# Recover the GGX roughness of the third plate of the Veach-style scene (truth 0.05).
scene: ../scenes/veach_mis.yaml
resolution: [128, 80]
integrator: {type: direct, estimator: mis_power}
reference_spp: 256
spp: 8
iterations: 60
parameters:
  plate3.alpha: {init: 0.25, lr: 0.02, min: 0.001, max: 1.0}
loss: log
