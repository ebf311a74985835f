camera: {fov: 40, width: 8, height: 8, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0]}}}
shapes: [{type: sphere, center: [0, .inf, 0]}]
