# mobi_plan/1 drafted by 'mobi plan draft' from world 'two_doors' (two_doors.yaml), blurred like a sketch, seed 1.
# What a person would know: halls, junctions, door order and sides, nominal sizes.
# Door states are unknown in drafts. Format: docs/plan.md.
format: mobi_plan/1
name: two_doors
description: drafted from world 'two_doors'
building: {id: two_door_building, halls: [main_hall, branch]}
start: {hall: main_hall, pose: [0.956, -0.117, -0.0067]}
halls:
  - {id: main_hall, axis: [[0.052, 0.08], [10.052, 0.166]], width: 1.87}
  - {id: branch, axis: [[6.094, 1.067], [6.178, 7.067]], width: 2.058}
junctions:
  - {id: j_main_hall_branch, connects: [{hall: main_hall, at: 6.055}, {hall: branch, at: 0.044}]}
doors:
  - {id: door_office_s, hall: main_hall, at: 8.504, side: right, width: 0.9, leads_to: office_s, order: 2, state: unknown}
  - {id: door_lab_hall, hall: main_hall, at: 2.582, side: left, width: 0.9, leads_to: lab, order: 1, state: unknown}
  - {id: door_lab_branch, hall: branch, at: 2.39, side: left, width: 0.9, leads_to: lab, order: 1, state: unknown}
rooms:
  - {id: office_s, doors: [door_office_s], size: [2.976, 3.416], goal_depth: 1.2}
  - {id: lab, doors: [door_lab_hall, door_lab_branch], size: [4.635, 4.509], goal_depth: 1.2}
