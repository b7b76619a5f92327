# A T-junction and a lab with two doors: a 2 m wide hall running east-west (10 m), a 2 m wide branch
# running north from x = 5..7, a lab north-west of them with a closed door on the hall (the short
# way) and an open one on the branch (the long way), and an office south of the hall behind an open
# door. Doors recessed 7 cm, as the paper's. Frame: map; x east, y north [m]. For the planner's
# must-shows: replanning around a closed door, routes through a T-junction.
format: mobi_world/1
name: two_doors
description: a T-junction, a lab with a closed door on the hall and an open one on the branch
ceiling: 2.6
materials:
  plaster: {grey: 170, specular: true}
  wood: {grey: 95, specular: true}
  concrete: {grey: 140, specular: false}
walls:
  - {id: main_south, points: [[0.0, -1.0], [10.0, -1.0]], material: plaster}
  - {id: main_north_w, points: [[0.0, 1.0], [5.0, 1.0], [5.0, 7.0]], material: plaster}   # then the branch's west wall
  - {id: main_north_e, points: [[10.0, 1.0], [7.0, 1.0], [7.0, 7.0]], material: plaster}  # then the branch's east wall
  - {id: main_west_end, points: [[0.0, -1.0], [0.0, 1.0]], material: concrete}
  - {id: main_east_end, points: [[10.0, -1.0], [10.0, 1.0]], material: concrete}
  - {id: branch_end, points: [[5.0, 7.0], [7.0, 7.0]], material: concrete}
  - {id: lab_walls, points: [[0.5, 1.0], [0.5, 5.5], [5.0, 5.5]], material: plaster}
  - {id: office_s_walls, points: [[7.0, -1.0], [7.0, -4.5], [10.0, -4.5], [10.0, -1.0]], material: plaster}
doors:
  # main_north_w runs west -> east along y = 1 (the lab on its left, north), then south -> north
  # along x = 5 (the lab on its left, west): 5 m + 2.5 m along it is (5, 3.5)
  - {id: door_lab_hall, wall: main_north_w, center: 2.5, width: 0.9, recess: 0.07, recess_side: left, state: closed, material: wood, leads_to: lab}
  - {id: door_lab_branch, wall: main_north_w, center: 7.5, width: 0.9, recess: 0.07, recess_side: left, state: open, material: wood, leads_to: lab}
  # main_south runs west -> east; the office on its right (south)
  - {id: door_office_s, wall: main_south, center: 8.5, width: 0.9, recess: 0.07, recess_side: right, state: open, material: wood, leads_to: office_s}
rooms:
  - {id: lab, polygon: [[0.5, 1.0], [5.0, 1.0], [5.0, 5.5], [0.5, 5.5]]}
  - {id: office_s, polygon: [[7.0, -4.5], [10.0, -4.5], [10.0, -1.0], [7.0, -1.0]]}
halls:
  - {id: main_hall, polygon: [[0.0, -1.0], [10.0, -1.0], [10.0, 1.0], [0.0, 1.0]]}
  - {id: branch, polygon: [[5.0, 1.0], [7.0, 1.0], [7.0, 7.0], [5.0, 7.0]]}
building:
  id: two_door_building
  floors: [{id: floor_1, halls: [main_hall, branch], rooms: [lab, office_s]}]
robot_start: [1.0, 0.0, 0.0]
