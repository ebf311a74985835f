camera: {fov: 40, width: 100000000, height: 100000000, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0]}}}
shapes: [{type: rectangle}]
