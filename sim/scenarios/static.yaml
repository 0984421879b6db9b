name: static
description: >-
  The freezing-robot test: 14 of the 20 people stand still (waiting, or talking in clusters of up to 3,
  anywhere in the arena, at least 1.2 m apart so a way through always remains) while 6 walk through as
  in default. Standing people never move, change goal or leave.
humans:
  standing:
    fraction: 0.7
    cluster_size_range: [1, 3]
    cluster_spread: 0.5
    area_half_size: 5.0
    gap: 1.2
