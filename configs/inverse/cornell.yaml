# Recover red/green reflectances and the light radiance of the Cornell box from grey.
scene: ../scenes/cornell_box.yaml
resolution: [64, 64]
integrator: {type: path, max_depth: 5, rr: none, estimator: mis_power}
reference_spp: 512
spp: 16
iterations: 80
parameters:
  red.reflectance:   {init: 0.5, lr: 0.05, min: 0.0, max: 1.0}
  green.reflectance: {init: 0.5, lr: 0.05, min: 0.0, max: 1.0}
  light.radiance:    {init: 10.0, lr: 1.0, min: 0.0}
lr_final: 0.1
