# Thesis §3.5.2-3.5.3: 100 trials per test case of Table 3.2.
trials: 100
test_cases: [1, 2, 3, 4, 5, 6, 7]
seed: 0
parts: null  # null: [env.part]
boards: null  # null: [env.board]
progress: true
workers: 1  # evaluation processes (same rows for any number); 2 uses both cores of a 2-core machine
record_video: true   # trial 0 of every test case as a video (both wrist cameras + side view) in <run dir>/videos
