# mobi_plan/1 drafted by 'mobi plan draft' from world 'room_posts' (room_posts.yaml), blurred like a sketch, seed 1.
# What a person would know: halls, junctions, door order and sides, nominal sizes.
# Door states are unknown in drafts. Format: docs/plan.md.
# note: door 'door_b' is 4.80 m from the nearest hall: left out
# note: door 'door_c' is 4.80 m from the nearest hall: left out
format: mobi_plan/1
name: room_posts
description: drafted from world 'room_posts'
building: {id: posts_building, halls: [aisle]}
start: {hall: aisle, pose: [1.587, 1.055, 0.0077]}
halls:
  - {id: aisle, axis: [[0.052, 0.684], [9.052, 0.762]], width: 1.122}
junctions: []
doors:
  - {id: door_a, hall: aisle, at: 2.636, side: right, width: 0.9, leads_to: store, order: 1, state: unknown}
rooms:
  - {id: store, doors: [door_a], size: [9.201, 2.919], goal_depth: 1.2}
