description: >
  A diffuse plane (reflectance 0.5) under a 1.6 x 1.0 rectangle light facing down at height 1
  (radiance 2). The irradiance at any plane point has a closed form (Lambert's polygon formula).
camera:
  fov: 45
  width: 64
  height: 64
  to_world: {look_at: {origin: [0, -3.0, 2.2], target: [0, 0, 0], up: [0, 0, 1]}}
integrator: {type: direct, estimator: mis_power}
spp: 64
materials:
  plane: {type: diffuse, reflectance: 0.5}
  black: {type: diffuse, reflectance: 0.0}
shapes:
  - name: plane
    type: rectangle
    transform: {scale: [4, 4, 1]}
    material: plane
  - name: light
    type: rectangle
    flip_normals: true
    transform: [{scale: [0.8, 0.5, 1]}, {translate: [0, 0, 1]}]
    material: black
    emitter: {radiance: 2.0}
