# Network family `straight`: a multi-lane road with slow leaders ahead of the ego and
# faster traffic in the passing lanes: follow or overtake.
#
# Every map is drawn from a seed: each parameter below independently (its own random
# stream), uniformly from its range or choices. Widen or narrow a range here (or in a copy
# passed as `--family my_straight.yaml`); the generator refuses values outside the hard
# limits in stage_sumo/scenarios/straight.py.
#   range: [low, high]     a real number, rounded to 0.01 (curvature: 0.0001)
#   integers: [low, high]  an integer, both ends included
#   choices: [a, b, ...]   one of the values
#
# Layout: two road sections of constant curvature (a straight, an arc or an S-bend); the ego
# drives their whole length in the rightmost lane behind slow vehicles.
family: straight
description: Multi-lane road with slower vehicles ahead; overtaking is possible.
parameters:
  lanes: {integers: [2, 4]}                     # lanes in the ego's direction
  two_way: {choices: [true, false]}             # an opposite carriageway beside the ego's
  opposite_lanes: {integers: [1, 2]}            # its lanes (two-way maps only)
  lane_width_m: {range: [3.0, 3.75]}
  speed_kmh: {range: [50.0, 70.0]}
  first_curvature_per_m: {range: [-0.0067, 0.0067]}   # 1/radius, + = bends left; |1/150 m| at most
  second_curvature_per_m: {range: [-0.0067, 0.0067]}
  first_length_m: {range: [300.0, 400.0]}
  second_length_m: {range: [300.0, 400.0]}
  passing_vehicles_per_hour: {range: [200.0, 400.0]}  # each lane left of the ego's
  opposite_vehicles_per_hour: {range: [200.0, 500.0]}
  slow_leader_speed_factor: {range: [0.5, 0.65]}      # slow leaders drive this share of the limit
traffic:
  density_range: [0.6, 1.4]
