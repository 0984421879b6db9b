name: tiny
base: default
time_limit: 10.0
humans: {num: 6, circle_radius: 4.0}
robot: {arena_half_size: 3.0, min_start_goal_dist: 4.0}
