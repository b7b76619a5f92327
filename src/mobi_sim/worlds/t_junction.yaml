# A T-junction: a 2.2 m wide hall running east-west (14 m) and a 2 m wide branch running north from
# its middle; office doors recessed 12 cm and 20 cm (deeper than the paper's 7 cm), one open.
# Frame: map; x east, y north [m]. For tests and experiments of the sonar interpretation.
format: mobi_world/1
name: t_junction
ceiling: 2.6
materials:
  plaster: {grey: 170, specular: true}
  wood: {grey: 95, specular: true}
  concrete: {grey: 140, specular: false}
walls:
  - {id: main_south, points: [[0.0, -1.1], [14.0, -1.1]], material: plaster}
  - {id: main_north_w, points: [[0.0, 1.1], [6.0, 1.1], [6.0, 9.0]], material: plaster}
  - {id: main_north_e, points: [[14.0, 1.1], [8.0, 1.1], [8.0, 9.0]], material: plaster}
  - {id: main_west_end, points: [[0.0, -1.1], [0.0, 1.1]], material: concrete}
  - {id: main_east_end, points: [[14.0, -1.1], [14.0, 1.1]], material: concrete}
  - {id: branch_end, points: [[6.0, 9.0], [8.0, 9.0]], material: concrete}
doors:
  # main_south runs west -> east; the rooms are on its right (south)
  - {id: door_s1, wall: main_south, center: 3.0, width: 0.9, recess: 0.12, recess_side: right, state: closed, material: wood, leads_to: room_s1}
  - {id: door_s2, wall: main_south, center: 7.0, width: 0.9, recess: 0.20, recess_side: right, state: closed, material: wood, leads_to: room_s2}
  - {id: door_s3, wall: main_south, center: 11.0, width: 0.9, recess: 0.12, recess_side: right, state: open, material: wood, leads_to: room_s3}
  # main_north_w's second segment runs south -> north along x = 6 (branch west side); rooms on its left (west)
  - {id: door_w1, wall: main_north_w, center: 10.0, width: 0.9, recess: 0.20, recess_side: left, state: closed, material: wood, leads_to: room_w1}
  # main_north_e's second segment runs south -> north along x = 8; rooms on its right (east)
  - {id: door_e1, wall: main_north_e, center: 10.5, width: 0.9, recess: 0.12, recess_side: right, state: closed, material: wood, leads_to: room_e1}
rooms:
  - {id: room_s1, polygon: [[1.0, -5.0], [5.0, -5.0], [5.0, -1.1], [1.0, -1.1]]}
  - {id: room_s2, polygon: [[5.0, -5.0], [9.0, -5.0], [9.0, -1.1], [5.0, -1.1]]}
  - {id: room_s3, polygon: [[9.0, -5.0], [13.0, -5.0], [13.0, -1.1], [9.0, -1.1]]}
  - {id: room_w1, polygon: [[2.0, 2.0], [6.0, 2.0], [6.0, 6.0], [2.0, 6.0]]}
  - {id: room_e1, polygon: [[8.0, 2.0], [12.0, 2.0], [12.0, 6.0], [8.0, 6.0]]}
halls:
  - {id: main_hall, polygon: [[0.0, -1.1], [14.0, -1.1], [14.0, 1.1], [0.0, 1.1]]}
  - {id: branch, polygon: [[6.0, 1.1], [8.0, 1.1], [8.0, 9.0], [6.0, 9.0]]}
building:
  id: t_building
  floors: [{id: floor_1, halls: [main_hall, branch], rooms: [room_s1, room_s2, room_s3, room_w1, room_e1]}]
robot_start: [1.0, 0.0, 0.0]
