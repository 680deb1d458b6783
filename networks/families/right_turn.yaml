# Network family `right_turn`: a right turn from a minor road onto a priority road with
# cross traffic both ways.
#
# Every map is drawn from a seed: each parameter below independently (its own random
# stream), uniformly from its range or choices. Widen or narrow a range here (or in a copy
# passed as `--family my_right_turn.yaml`); the generator refuses values outside the hard
# limits in stage_sumo/scenarios/right_turn.py.
#   range: [low, high]     a real number, rounded to 0.01
#   integers: [low, high]  an integer, both ends included
#   choices: [a, b, ...]   one of the values
#
# Layout: the main road runs west-east (priority); the ego comes up the minor road from the
# south and turns right onto the eastbound main road, merging ahead of traffic from its left.
family: right_turn
description: Right turn from a minor road onto a priority road with cross traffic both ways.
parameters:
  junction: {choices: [four_way, t_junction]}   # t_junction: no northern arm
  turn_angle_deg: {range: [70.0, 110.0]}        # angle between the minor road and the target (east) arm
  main_lanes: {integers: [1, 3]}                # target lanes (and lanes of the opposite direction)
  main_lane_width_m: {range: [3.0, 3.75]}
  side_lane_width_m: {range: [3.0, 3.75]}
  main_speed_kmh: {range: [40.0, 60.0]}         # slower priority traffic holds the merge zone longer
  side_speed_kmh: {range: [30.0, 50.0]}
  corner_radius_m: {range: [4.0, 15.0]}         # turning radius of the junction corners
  approach_length_m: {range: [60.0, 150.0]}     # ego spawn point to the junction centre
  arm_length_m: {range: [150.0, 250.0]}
  from_left_vehicles_per_hour_per_lane: {range: [120.0, 280.0]}   # eastbound: the traffic the ego merges into
  from_right_vehicles_per_hour_per_lane: {range: [80.0, 220.0]}    # westbound
traffic:
  density_range: [0.6, 1.4]
