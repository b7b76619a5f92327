# A 9 m x 6 m room with three round posts and a square column, and doors recessed by other depths
# (4 cm and 15 cm) than the paper's 7 cm. No hall polygon covers the whole room on purpose: the
# labels decide nothing about what echoes. For tests and experiments of the sonar interpretation.
format: mobi_world/1
name: room_posts
ceiling: 3.0
materials:
  plaster: {grey: 170, specular: true}
  wood: {grey: 95, specular: true}
  brick: {grey: 120, specular: false}
  concrete: {grey: 140, specular: false}
walls:
  - id: room_walls
    points: [[0.0, 0.0], [9.0, 0.0], [9.0, 6.0], [0.0, 6.0], [0.0, 0.0]]
    material: plaster
doors:
  # segment 0 runs west -> east along y = 0: outside is its right (south)
  - {id: door_a, wall: room_walls, center: 2.5, width: 0.9, recess: 0.04, recess_side: right, state: closed, material: wood, leads_to: store}
  # segment 2 runs east -> west along y = 6 (15 m .. 24 m along the polyline): outside is its right (north)
  - {id: door_b, wall: room_walls, center: 19.0, width: 0.9, recess: 0.15, recess_side: right, state: closed, material: wood, leads_to: store}
  - {id: door_c, wall: room_walls, center: 22.0, width: 0.9, recess: 0.15, recess_side: right, state: closed, material: wood, leads_to: store}
posts:
  - {id: post_1, center: [3.0, 2.0], radius: 0.12, material: brick}
  - {id: post_2, center: [6.0, 2.0], radius: 0.12, material: brick}
  - {id: post_3, center: [4.5, 4.2], radius: 0.15, material: plaster}
  - {id: column, center: [7.5, 4.5], size: [0.3, 0.3], yaw: 0.3, material: concrete}
rooms:
  - {id: hall_room, polygon: [[0.0, 0.0], [9.0, 0.0], [9.0, 6.0], [0.0, 6.0]]}
  - {id: store, polygon: [[0.0, -3.0], [9.0, -3.0], [9.0, 0.0], [0.0, 0.0]]}
halls:
  - {id: aisle, polygon: [[0.0, 0.0], [9.0, 0.0], [9.0, 1.2], [0.0, 1.2]]}
building:
  id: posts_building
  floors: [{id: floor_1, halls: [aisle], rooms: [hall_room, store]}]
robot_start: [1.5, 1.0, 0.0]
