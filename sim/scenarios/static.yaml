name: static
description: >-
  The freezing-robot test: 17 of the 20 people stand still in the middle of the arena (waiting alone,
  or talking in clusters of up to 4), the other 3 walk through as in default. Clusters keep 0.7 m of
  free space from each other and from the robot's start and goal: wider than the robot (0.6 m), so a
  collision-free way always exists, but narrower than the personal space most planners keep on both
  sides, so it is often not the straight one. Standing people never move, change goal or leave.
humans:
  standing:
    fraction: 0.85
    cluster_size_range: [1, 4]
    cluster_spread: 0.8
    area_half_size: 4.0
    gap: 0.7
