# Keyword arguments of peginsert.envs.make_env (test_case and seed are set by the evaluation).
# Further make_env overrides can be added from the command line, e.g. +env.friction=0.5.
part: part1
board: null  # null: the part's default board
pixels: false  # the baselines are state-based
image_size: 64
