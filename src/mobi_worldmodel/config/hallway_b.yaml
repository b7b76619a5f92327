# mobi_worldmodel's second Fig 11 world, derived from Mobi's default building: one floor with a long hallway (corridor_1, 22 m east-west, 2 m wide),
# eight offices behind doors recessed 7 cm (the paper's door corners), two of them open, a round
# pillar in the hallway, and an L-turn at the east end into a second hall (corridor_2, running
# north) with two more offices and a square column.
# Frame: map; x east, y north [m]. The robot starts in the west end of corridor_1 facing east.
format: mobi_world/1
name: worldmodel_hallway_b
description: the default hallway re-furnished for the world model (mobi_worldmodel) - doors moved and widened, door recesses 12 cm, a second pillar and a square column on the corridor sides
ceiling: 2.6
materials:
  plaster: {grey: 170, specular: true}    # painted walls: smooth
  wood:    {grey: 95,  specular: true}    # door panels and jambs
  brick:   {grey: 120, specular: false}   # rough: the pillar
  concrete: {grey: 140, specular: false}  # the end walls and the column
walls:
  # --- corridor_1 (y in [-1, 1]) ---
  - id: corridor_north                   # west -> east; offices on its left (north)
    points: [[0.0, 1.0], [20.0, 1.0]]
    material: plaster
  - id: corridor_south                   # west -> east; offices on its right (south)
    points: [[0.0, -1.0], [22.0, -1.0]]
    material: plaster
  - id: corridor_west_end
    points: [[0.0, -1.0], [0.0, 1.0]]
    material: concrete
  # --- corridor_2 (x in [20, 22]), the L-turn ---
  - id: hall2_west                        # south -> north
    points: [[20.0, 1.0], [20.0, 12.0]]
    material: plaster
  - id: hall2_east                        # south -> north; offices on its right (east)
    points: [[22.0, -1.0], [22.0, 12.0]]
    material: plaster
  - id: hall2_north_end
    points: [[20.0, 12.0], [22.0, 12.0]]
    material: concrete
  # --- office blocks ---
  - id: north_block                       # outline of offices 101..107
    points: [[2.0, 1.0], [2.0, 5.0], [18.0, 5.0], [18.0, 1.0]]
    material: plaster
  - {id: north_wall_103, points: [[6.0, 1.0], [6.0, 5.0]], material: plaster}
  - {id: north_wall_105, points: [[10.0, 1.0], [10.0, 5.0]], material: plaster}
  - {id: north_wall_107, points: [[14.0, 1.0], [14.0, 5.0]], material: plaster}
  - id: south_block                       # outline of offices 102..108
    points: [[2.0, -1.0], [2.0, -5.0], [18.0, -5.0], [18.0, -1.0]]
    material: plaster
  - {id: south_wall_104, points: [[6.0, -1.0], [6.0, -5.0]], material: plaster}
  - {id: south_wall_106, points: [[10.0, -1.0], [10.0, -5.0]], material: plaster}
  - {id: south_wall_108, points: [[14.0, -1.0], [14.0, -5.0]], material: plaster}
  - id: east_block                        # outline of offices 201, 203
    points: [[22.0, 2.0], [26.0, 2.0], [26.0, 10.0], [22.0, 10.0]]
    material: plaster
  - {id: east_wall_203, points: [[22.0, 6.0], [26.0, 6.0]], material: plaster}
doors:
  # north side: corridor_north runs west -> east, the offices are on its left
  - {id: door_101, wall: corridor_north, center: 3.2,  width: 1.0, recess: 0.12, recess_side: left,  state: closed, material: wood, leads_to: office_101}
  - {id: door_103, wall: corridor_north, center: 6.8,  width: 0.8, recess: 0.12, recess_side: left,  state: closed, material: wood, leads_to: office_103}
  - {id: door_105, wall: corridor_north, center: 9.6,  width: 1.1, recess: 0.12, recess_side: left,  state: open,   material: wood, leads_to: office_105}
  - {id: door_107, wall: corridor_north, center: 16.0, width: 0.9, recess: 0.07, recess_side: left,  state: closed, material: wood, leads_to: office_107}
  # south side: corridor_south runs west -> east, the offices are on its right
  - {id: door_102, wall: corridor_south, center: 4.6,  width: 0.9, recess: 0.12, recess_side: right, state: closed, material: wood, leads_to: office_102}
  - {id: door_104, wall: corridor_south, center: 8.4,  width: 1.0, recess: 0.12, recess_side: right, state: open,   material: wood, leads_to: office_104}
  - {id: door_106, wall: corridor_south, center: 12.5, width: 0.9, recess: 0.07, recess_side: right, state: closed, material: wood, leads_to: office_106}
  - {id: door_108, wall: corridor_south, center: 16.5, width: 0.9, recess: 0.07, recess_side: right, state: closed, material: wood, leads_to: office_108}
  # corridor_2: hall2_east runs south -> north, the offices are on its right (east)
  - {id: door_201, wall: hall2_east, center: 5.0,  width: 0.9, recess: 0.07, recess_side: right, state: closed, material: wood, leads_to: office_201}
  - {id: door_203, wall: hall2_east, center: 9.0,  width: 0.9, recess: 0.07, recess_side: right, state: closed, material: wood, leads_to: office_203}
posts:
  - {id: pillar_a, center: [10.0, -0.7], radius: 0.12, material: brick}
  - {id: pillar_c, center: [5.7, 0.78], radius: 0.10, material: brick}
  - {id: column_d, center: [7.6, -0.82], size: [0.2, 0.2], yaw: 0.3, material: concrete}
  - {id: column_b, center: [21.6, 8.0], size: [0.25, 0.25], yaw: 0.0, material: concrete}
rooms:
  - {id: office_101, polygon: [[2.0, 1.0], [6.0, 1.0], [6.0, 5.0], [2.0, 5.0]]}
  - {id: office_103, polygon: [[6.0, 1.0], [10.0, 1.0], [10.0, 5.0], [6.0, 5.0]]}
  - {id: office_105, polygon: [[10.0, 1.0], [14.0, 1.0], [14.0, 5.0], [10.0, 5.0]]}
  - {id: office_107, polygon: [[14.0, 1.0], [18.0, 1.0], [18.0, 5.0], [14.0, 5.0]]}
  - {id: office_102, polygon: [[2.0, -5.0], [6.0, -5.0], [6.0, -1.0], [2.0, -1.0]]}
  - {id: office_104, polygon: [[6.0, -5.0], [10.0, -5.0], [10.0, -1.0], [6.0, -1.0]]}
  - {id: office_106, polygon: [[10.0, -5.0], [14.0, -5.0], [14.0, -1.0], [10.0, -1.0]]}
  - {id: office_108, polygon: [[14.0, -5.0], [18.0, -5.0], [18.0, -1.0], [14.0, -1.0]]}
  - {id: office_201, polygon: [[22.0, 2.0], [26.0, 2.0], [26.0, 6.0], [22.0, 6.0]]}
  - {id: office_203, polygon: [[22.0, 6.0], [26.0, 6.0], [26.0, 10.0], [22.0, 10.0]]}
halls:
  - {id: corridor_1, polygon: [[0.0, -1.0], [20.0, -1.0], [20.0, 1.0], [0.0, 1.0]]}
  - {id: corridor_2, polygon: [[20.0, -1.0], [22.0, -1.0], [22.0, 12.0], [20.0, 12.0]]}
building:
  id: stanford_building
  name: the hallway of the 1987 experiment, stylised
  floors:
    - id: floor_1
      halls: [corridor_1, corridor_2]
      rooms: [office_101, office_103, office_105, office_107, office_102, office_104,
              office_106, office_108, office_201, office_203]
robot_start: [1.0, 0.0, 0.0]
