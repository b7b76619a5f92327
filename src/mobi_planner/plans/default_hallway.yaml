# mobi_plan/1 drafted by 'mobi plan draft' from world 'default_hallway' (default_hallway.yaml), blurred like a sketch, seed 1.
# What a person would know: halls, junctions, door order and sides, nominal sizes.
# Door states are unknown in drafts. Format: docs/plan.md.
format: mobi_plan/1
name: default_hallway
description: drafted from world 'default_hallway'
building: {id: stanford_building, halls: [corridor_1, corridor_2]}
start: {hall: corridor_1, pose: [0.816, -0.102, -0.0019]}
halls:
  - {id: corridor_1, axis: [[0.052, 0.037], [20.051, 0.21]], width: 1.87}
  - {id: corridor_2, axis: [[21.044, -0.932], [21.227, 12.066]], width: 2.058}
junctions:
  - {id: j_corridor_1_corridor_2, connects: [{hall: corridor_1, at: 20.0}, {hall: corridor_2, at: 1.044}]}
doors:
  - {id: door_101, hall: corridor_1, at: 4.004, side: left, width: 0.9, leads_to: office_101, order: 2, state: unknown}
  - {id: door_103, hall: corridor_1, at: 8.082, side: left, width: 0.9, leads_to: office_103, order: 4, state: unknown}
  - {id: door_105, hall: corridor_1, at: 11.89, side: left, width: 0.9, leads_to: office_105, order: 5, state: unknown}
  - {id: door_107, hall: corridor_1, at: 15.976, side: left, width: 0.9, leads_to: office_107, order: 7, state: unknown}
  - {id: door_102, hall: corridor_1, at: 3.428, side: right, width: 0.9, leads_to: office_102, order: 1, state: unknown}
  - {id: door_104, hall: corridor_1, at: 7.59, side: right, width: 0.9, leads_to: office_104, order: 3, state: unknown}
  - {id: door_106, hall: corridor_1, at: 12.506, side: right, width: 0.9, leads_to: office_106, order: 6, state: unknown}
  - {id: door_108, hall: corridor_1, at: 16.456, side: right, width: 0.9, leads_to: office_108, order: 8, state: unknown}
  - {id: door_201, hall: corridor_2, at: 4.883, side: right, width: 0.9, leads_to: office_201, order: 1, state: unknown}
  - {id: door_203, hall: corridor_2, at: 8.961, side: right, width: 0.9, leads_to: office_203, order: 2, state: unknown}
rooms:
  - {id: office_101, doors: [door_101], size: [4.002, 3.945], goal_depth: 1.2}
  - {id: office_103, doors: [door_103], size: [4.259, 4.201], goal_depth: 1.2}
  - {id: office_105, doors: [door_105], size: [3.458, 3.622], goal_depth: 1.2}
  - {id: office_107, doors: [door_107], size: [3.965, 3.916], goal_depth: 1.2}
  - {id: office_102, doors: [door_102], size: [4.043, 4.043], goal_depth: 1.2}
  - {id: office_104, doors: [door_104], size: [4.424, 3.778], goal_depth: 1.2}
  - {id: office_106, doors: [door_106], size: [3.924, 4.409], goal_depth: 1.2}
  - {id: office_108, doors: [door_108], size: [4.129, 4.133], goal_depth: 1.2}
  - {id: office_201, doors: [door_201], size: [3.897, 3.67], goal_depth: 1.2}
  - {id: office_203, doors: [door_203], size: [4.033, 4.022], goal_depth: 1.2}
