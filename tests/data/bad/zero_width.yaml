camera: {fov: 40, width: 0, height: 8, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0]}}}
shapes: [{type: rectangle}]
