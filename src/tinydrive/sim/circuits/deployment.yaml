# The deployment circuit: where the loop's students drive after their initial training
# on the figure-eight. Another layout and mix of pieces: tighter 0.45 m turns, S-bends
# (35 and 40 degree arcs of opposite sense), a turn built of a wide and a tight 45-degree
# arc, the finish line in the right-hand loop, and the speed-limit zone over an S-bend in
# the left-hand loop. The two loops meet at a crossing at the origin, as in the
# figure-eight; the straights closing each loop were solved for exactly.
name: deployment
track_width_m: 0.61
line_width_m: 0.0254
start:
  x_m: -0.305
  y_m: 0.0
  heading_deg: 0
pieces:
- type: crossing
- type: straight
  length_m: 0.948
- type: finish_line
  length_m: 0.5
- type: straight
  length_m: 0.8
- type: right_arc
  radius_m: 0.45
  angle_deg: 90
- type: straight
  length_m: 0.6018
- type: right_arc
  radius_m: 0.45
  angle_deg: 90
- type: straight
  length_m: 1.0
- type: left_arc
  radius_m: 0.7
  angle_deg: 35
- type: right_arc
  radius_m: 0.7
  angle_deg: 35
- type: straight
  length_m: 0.3
- type: right_arc
  radius_m: 0.45
  angle_deg: 90
- type: straight
  length_m: 1.0
- type: crossing
- type: straight
  length_m: 0.37
- type: start_speed_limit
  length_m: 0.5
- type: straight
  length_m: 0.5
- type: left_arc
  radius_m: 0.8
  angle_deg: 45
- type: left_arc
  radius_m: 0.45
  angle_deg: 45
- type: straight
  length_m: 0.5
- type: right_arc
  radius_m: 0.7
  angle_deg: 40
- type: left_arc
  radius_m: 0.7
  angle_deg: 40
- type: straight
  length_m: 0.4
- type: end_speed_limit
  length_m: 0.5
- type: straight
  length_m: 0.4
- type: left_arc
  radius_m: 0.45
  angle_deg: 90
- type: straight
  length_m: 1.8
- type: left_arc
  radius_m: 0.45
  angle_deg: 90
- type: straight
  length_m: 2.9474
