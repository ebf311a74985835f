description: >
  The Cornell box of Mitsuba 3's mi.cornell_box() (same geometry, colours and camera as
  ../shared/scenes/cornell_box.xml): 256x256, fov 39.3077 on the smaller axis, box filter,
  path tracer with max_depth 8.
camera:
  fov: 39.3077
  fov_axis: smaller
  width: 256
  height: 256
  to_world: {matrix: [-1, 0, 0, 0,  0, 0.9999999, 0, 0,  0, 0, -0.9999999, 3.9,  0, 0, 0, 1]}
# the light is sampled by area, as in the XML version (and Mitsuba): the two files are one scene
integrator: {type: path, max_depth: 8, estimator: {preset: mis_power, light: area}}
spp: 64
materials:
  white: {type: diffuse, reflectance: [0.885809, 0.698859, 0.666422]}
  red: {type: diffuse, reflectance: [0.570068, 0.0430135, 0.0443706]}
  green: {type: diffuse, reflectance: [0.105421, 0.37798, 0.076425]}
shapes:
  - name: light
    type: rectangle
    transform: {matrix: [0.23, 0, 0, 0,  0, 0, -0.19, 0.99,  0, 0.19, 0, 0.01,  0, 0, 0, 1]}
    material: white
    emitter: {radiance: [18.387, 13.9873, 6.75357]}
  - name: floor
    type: rectangle
    transform: {matrix: [0.9999999, 0, 0, 0,  0, 0, 1, -1,  0, -1, 0, 0,  0, 0, 0, 1]}
    material: white
  - name: ceiling
    type: rectangle
    transform: {matrix: [0.9999999, 0, 0, 0,  0, 0, -1, 1,  0, 1, 0, 0,  0, 0, 0, 1]}
    material: white
  - name: back
    type: rectangle
    transform: {matrix: [1, 0, 0, 0,  0, 1, 0, 0,  0, 0, 1, -1,  0, 0, 0, 1]}
    material: white
  - name: green-wall
    type: rectangle
    transform: {matrix: [0, 0, -1, 1,  0, 0.9999999, 0, 0,  1, 0, 0, 0,  0, 0, 0, 1]}
    material: green
  - name: red-wall
    type: rectangle
    transform: {matrix: [0, 0, 1, -1,  0, 0.9999999, 0, 0,  -1, 0, 0, 0,  0, 0, 0, 1]}
    material: red
  - name: small-box
    type: cube
    transform: {matrix: [0.2868915, 0, -0.08771151, 0.335,  0, 0.3, 0, -0.7,  0.08771151, 0, 0.2868915, 0.38,  0, 0, 0, 1]}
    material: white
  - name: large-box
    type: cube
    transform: {matrix: [0.2849098, 0, 0.09394914, -0.33,  0, 0.61, 0, -0.4,  -0.09394914, 0, 0.2849098, -0.28,  0, 0, 0, 1]}
    material: white
