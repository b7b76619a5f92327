# A small example world: one 6 m x 4 m room (walls as one closed polyline, counter-clockwise),
# a closed door recessed 7 cm in the north wall, an open door in the east wall and a round post.
# Handy for quick experiments and tests of sensor models.
format: mobi_world/1
name: box_room
ceiling: 2.5
materials:
  plaster: {grey: 170, specular: true}
  wood: {grey: 95, specular: true}
  brick: {grey: 120, specular: false}
walls:
  - id: room_walls
    points: [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0], [0.0, 0.0]]
    material: plaster
doors:
  # segment 2 runs east -> west along y = 4 (10 m .. 16 m along the polyline); outside is its right
  - {id: door_n, wall: room_walls, center: 13.0, width: 0.9, recess: 0.07, recess_side: right,
     state: closed, material: wood, leads_to: room}
  # segment 1 runs south -> north along x = 6 (6 m .. 10 m along the polyline)
  - {id: door_e, wall: room_walls, center: 8.0, width: 0.9, state: open, leads_to: room}
posts:
  - {id: post, center: [4.5, 1.0], radius: 0.1, material: brick}
rooms:
  - {id: room, polygon: [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]]}
building:
  id: box_building
  floors: [{id: ground, rooms: [room]}]
robot_start: [1.5, 2.0, 0.0]
