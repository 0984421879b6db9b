name: groups-loose
description: >-
  The first groups design (easier than default for every planner, unlike the paper's): humans come in
  cohesive groups of 2 to 5 that share a goal and its changes, spawn
  within about 1 m of the group centre and keep their formation while ORCA still keeps them apart.
humans:
  groups:
    size_range: [2, 5]
    spawn_spread: 1.0
    cohesion_gain: 1.0
    member_safety_space: 0.02
    spawn_clearance: centre  # the rule its results were made with (see groups.yaml)
