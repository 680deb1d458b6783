# Network family `left_turn`: an unprotected left turn across oncoming priority traffic.
#
# Every map is drawn from a seed: each parameter below independently (its own random
# stream), uniformly from its range or choices. Widen or narrow a range here (or in a copy
# passed as `--family my_left_turn.yaml`); the generator refuses values outside the hard
# limits in stage_sumo/scenarios/left_turn.py, which keep the map buildable and drivable.
#   range: [low, high]     a real number, rounded to 0.01
#   integers: [low, high]  an integer, both ends included
#   choices: [a, b, ...]   one of the values
#
# Layout: the main road runs west-east (priority); the side road crosses it at the centre.
# The ego comes from the west in the main road's leftmost lane and turns left onto the
# side road's northern arm; oncoming vehicles from the east have priority over it.
family: left_turn
description: Unprotected left turn at an unsignalised junction; oncoming traffic has priority.
parameters:
  junction: {choices: [four_way, t_junction]}   # t_junction: the side road has no southern arm
  turn_angle_deg: {range: [70.0, 110.0]}        # angle between the ego's approach arm and its exit arm
  main_lanes: {integers: [1, 3]}                # lanes per direction on the main road (ego and oncoming)
  side_lanes: {integers: [1, 2]}                # lanes per direction on the side road
  main_lane_width_m: {range: [3.0, 3.75]}
  side_lane_width_m: {range: [3.0, 3.75]}
  main_speed_kmh: {range: [30.0, 60.0]}
  side_speed_kmh: {range: [30.0, 50.0]}
  approach_length_m: {range: [60.0, 150.0]}     # ego spawn point to the junction centre
  arm_length_m: {range: [150.0, 250.0]}         # the other arms, junction centre to their end
  oncoming_vehicles_per_hour: {range: [250.0, 500.0]}  # straight-on oncoming flow, all lanes together
  cross_vehicles_per_hour: {range: [30.0, 90.0]}       # each side-road flow
# Copied into every map's scenario.yaml (not drawn per map).
traffic:
  density_range: [0.6, 1.3]     # every flow's rate times a factor drawn per episode
