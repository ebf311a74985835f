description: >
  Veach-style MIS scene: four plates of increasing GGX roughness (alpha 0.005, 0.02, 0.05, 0.1)
  reflect four sphere lights of equal power whose radii span 30x (0.03 .. 0.9; radiance
  proportional to 1/r^2). Light sampling wins on rough plates and small lights, BSDF sampling
  on smooth plates and large lights; MIS should do well everywhere. The spheres are analytic
  (light sampling by the cone each subtends).
camera:
  fov: 38
  width: 256
  height: 160
  to_world: {look_at: {origin: [0, 2, 15], target: [0, -2, 2.5], up: [0, 1, 0]}}
integrator: {type: direct, estimator: mis_power}
spp: 16
materials:
  plate1: {type: roughconductor, distribution: ggx, alpha: 0.005, specular_reflectance: 0.8}
  plate2: {type: roughconductor, distribution: ggx, alpha: 0.02, specular_reflectance: 0.8}
  plate3: {type: roughconductor, distribution: ggx, alpha: 0.05, specular_reflectance: 0.8}
  plate4: {type: roughconductor, distribution: ggx, alpha: 0.1, specular_reflectance: 0.8}
  black: {type: diffuse, reflectance: 0.0}
shapes:
  - name: plate1
    type: rectangle
    transform: {matrix: [4, 0, 0, 0, 0, 0.0705217, 0.987644, -3.1, 0, -0.44444, 0.156715, 3.9, 0, 0, 0, 1]}
    material: plate1
  - name: plate2
    type: rectangle
    transform: {matrix: [4, 0, 0, 0, 0, 0.107281, 0.971167, -2.55, 0, -0.437025, 0.238402, 2.75, 0, 0, 0, 1]}
    material: plate2
  - name: plate3
    type: rectangle
    transform: {matrix: [4, 0, 0, 0, 0, 0.15671, 0.937404, -2, 0, -0.421832, 0.348245, 1.6, 0, 0, 0, 1]}
    material: plate3
  - name: plate4
    type: rectangle
    transform: {matrix: [4, 0, 0, 0, 0, 0.237351, 0.849588, -1.45, 0, -0.382315, 0.527446, 0.45, 0, 0, 0, 1]}
    material: plate4
  - name: light1
    type: sphere
    center: [-3.75, 0.5, 0.0]
    radius: 0.03
    material: black
    emitter: {radiance: 1111.11}
  - name: light2
    type: sphere
    center: [-1.25, 0.5, 0.0]
    radius: 0.1
    material: black
    emitter: {radiance: 100}
  - name: light3
    type: sphere
    center: [1.25, 0.5, 0.0]
    radius: 0.3
    material: black
    emitter: {radiance: 11.1111}
  - name: light4
    type: sphere
    center: [3.75, 0.5, 0.0]
    radius: 0.9
    material: black
    emitter: {radiance: 1.23457}
lights:
  - {type: constant, radiance: 0.02}
