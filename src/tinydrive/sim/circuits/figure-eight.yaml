# The built-in circuit: a figure-eight with every state.
# Two square loops of three 90-degree turns meet at a crossing centred on the
# origin: the car crosses it heading east, runs the south-east loop turning
# right, crosses it again heading north, and runs the north-west loop turning
# left.
# Turn radius 0.60 m on the centreline: with the camera's 1.0 m field of view
# 0.40 m ahead, the white then reaches the inner image border (9 cm to spare)
# and the outer edge shows at pixel ~97, as in the published LeftTurn frames
# (reference/track-camera-expert.md section 2: right edge at px 97-106).
# Speed-limit zone: from the StartSpeedLimit marking over two turns to the
# EndSpeedLimit marking. Markings sit in the middle of 2 m straights, so that
# the car has straightened up after a turn before its camera reaches them.
# Loop geometry: out straight A = C + R (2.6 m from the crossing centre),
# B = 1.0 m, C = 2.0 m, back straight B + R = 1.6 m.
name: figure-eight
track_width_m: 0.61
line_width_m: 0.0254
start: {x_m: -0.305, y_m: 0.0, heading_deg: 0}
pieces:
  - {type: crossing}                       # heading east
  - {type: straight, length_m: 0.8}
  - {type: start_speed_limit, length_m: 0.5}
  - {type: straight, length_m: 0.995}
  - {type: right_arc, radius_m: 0.6, angle_deg: 90}
  - {type: straight, length_m: 1.0}
  - {type: right_arc, radius_m: 0.6, angle_deg: 90}
  - {type: straight, length_m: 0.75}
  - {type: end_speed_limit, length_m: 0.5}
  - {type: straight, length_m: 0.75}
  - {type: right_arc, radius_m: 0.6, angle_deg: 90}
  - {type: straight, length_m: 1.295}
  - {type: crossing}                       # heading north
  - {type: straight, length_m: 2.295}
  - {type: left_arc, radius_m: 0.6, angle_deg: 90}
  - {type: straight, length_m: 1.0}
  - {type: left_arc, radius_m: 0.6, angle_deg: 90}
  - {type: straight, length_m: 0.75}
  - {type: finish_line, length_m: 0.5}
  - {type: straight, length_m: 0.75}
  - {type: left_arc, radius_m: 0.6, angle_deg: 90}
  - {type: straight, length_m: 1.295}
