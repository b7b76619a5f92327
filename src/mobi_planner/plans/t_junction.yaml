# mobi_plan/1 drafted by 'mobi plan draft' from world 't_junction' (t_junction.yaml), blurred like a sketch, seed 1.
# What a person would know: halls, junctions, door order and sides, nominal sizes.
# Door states are unknown in drafts. Format: docs/plan.md.
format: mobi_plan/1
name: t_junction
description: drafted from world 't_junction'
building: {id: t_building, halls: [main_hall, branch]}
start: {hall: main_hall, pose: [0.717, -0.026, -0.0111]}
halls:
  - {id: main_hall, axis: [[0.052, 0.063], [14.052, 0.184]], width: 2.057}
  - {id: branch, axis: [[7.08, 1.167], [7.191, 9.067]], width: 2.058}
junctions:
  - {id: j_main_hall_branch, connects: [{hall: main_hall, at: 7.055}, {hall: branch, at: 0.044}]}
doors:
  - {id: door_s1, hall: main_hall, at: 3.004, side: right, width: 0.9, leads_to: room_s1, order: 1, state: unknown}
  - {id: door_s2, hall: main_hall, at: 7.082, side: right, width: 0.9, leads_to: room_s2, order: 2, state: unknown}
  - {id: door_s3, hall: main_hall, at: 10.89, side: right, width: 0.9, leads_to: room_s3, order: 3, state: unknown}
  - {id: door_w1, hall: branch, at: 3.976, side: left, width: 0.9, leads_to: room_w1, order: 1, state: unknown}
  - {id: door_e1, hall: branch, at: 4.428, side: right, width: 0.9, leads_to: room_e1, order: 2, state: unknown}
rooms:
  - {id: room_s1, doors: [door_s1], size: [4.12, 3.908], goal_depth: 1.2}
  - {id: room_s2, doors: [door_s2], size: [3.942, 3.748], goal_depth: 1.2}
  - {id: room_s3, doors: [door_s3], size: [3.949, 3.902], goal_depth: 1.2}
  - {id: room_w1, doors: [door_w1], size: [3.945, 4.259], goal_depth: 1.2}
  - {id: room_e1, doors: [door_e1], size: [4.201, 3.458], goal_depth: 1.2}
