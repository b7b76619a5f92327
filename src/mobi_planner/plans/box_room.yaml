# mobi_plan/1 drafted by 'mobi plan draft' from world 'box_room' (box_room.yaml), blurred like a sketch, seed 1.
# What a person would know: halls, junctions, door order and sides, nominal sizes.
# Door states are unknown in drafts. Format: docs/plan.md.
# note: the world has no halls: one pseudo-hall 'pseudo_hall' spans the whole floor (6.00 m x 4.00 m)
format: mobi_plan/1
name: box_room
description: drafted from world 'box_room'
building: {id: box_building, halls: [pseudo_hall]}
start: {hall: pseudo_hall, pose: [1.555, 2.044, 0.0007]}
halls:
  - {id: pseudo_hall, axis: [[0.052, 2.097], [6.052, 2.149]], width: 3.739}
junctions: []
doors:
  - {id: door_e, hall: pseudo_hall, at: 6.0, side: right, width: 0.9, leads_to: room, order: 2, state: unknown}
  - {id: door_n, hall: pseudo_hall, at: 3.067, side: left, width: 0.9, leads_to: room, order: 1, state: unknown}
rooms:
  - {id: room, doors: [door_e, door_n], size: [5.839, 4.116], goal_depth: 1.2}
