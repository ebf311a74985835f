description: >
  plane_rect_light.yaml with the plane made of the user plugin `diffuse_uniform`
  (configs/plugins/user_plugins.py): the same expected image as the diffuse plane.
plugins: [../plugins/user_plugins.py]
camera:
  fov: 45
  width: 64
  height: 64
  to_world: {look_at: {origin: [0, -3.0, 2.2], target: [0, 0, 0], up: [0, 0, 1]}}
integrator: {type: direct, estimator: mis_sqrt}
spp: 64
materials:
  plane: {type: diffuse_uniform, reflectance: 0.5}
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
