name: veach_mis
description: Light vs BRDF sampling vs MIS (balance, power, arithmetic mean) on the Veach scene.
scene: ../scenes/veach_mis.yaml
resolution: [128, 80]
reference: {spp: 2048, integrator: {type: direct, estimator: mis_power}}
seeds: 3
spp: [4, 16, 64]
metrics: [mse, relmse, psnr, ssim]
# plate rows at 128x80 (y0, y1, x0, x1); plate1 is the smoothest (alpha 0.005), nearest the camera
regions:
  plate4: [21, 30, 0, 128]
  plate3: [32, 40, 0, 128]
  plate2: [45, 53, 0, 128]
  plate1: [58, 67, 0, 128]
settings:
  - {label: light,       integrator: {type: direct, estimator: light}}
  - {label: bsdf,        integrator: {type: direct, estimator: bsdf}}
  - {label: mis_mean,    integrator: {type: direct, estimator: mis_mean}}
  - {label: mis_balance, integrator: {type: direct, estimator: mis_balance}}
  - {label: mis_power,   integrator: {type: direct, estimator: mis_power}}
out: outputs/studies/veach_mis
