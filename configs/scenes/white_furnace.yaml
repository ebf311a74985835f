description: >
  White furnace: inside a closed cube whose inner faces emit Le = 1 and reflect diffusely with
  albedo a = 0.5, every pixel converges to Le / (1 - a) = 2 (with max_depth D: the truncated
  sum Le (1 - a^D) / (1 - a)).
camera:
  fov: 80
  width: 32
  height: 32
  to_world: {look_at: {origin: [0.1, 0.2, 0.3], target: [0.5, -0.3, -1.0], up: [0, 1, 0]}}
integrator: {type: path, max_depth: -1, rr: throughput, rr_depth: 3, estimator: mis}
spp: 64
materials:
  wall: {type: diffuse, reflectance: 0.5}
shapes:
  - name: box
    type: cube
    flip_normals: true
    material: wall
    emitter: {radiance: 1.0}
