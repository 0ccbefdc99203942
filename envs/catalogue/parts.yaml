# Parts held by the gripper. Lengths in mm, colours RGB in [0, 1].
# pins: leads (capsule, rounded tips) or pegs (box / cylinder); pos is relative to the footprint centre.
# A new part is a new entry here (or a PartSpec / YAML file passed to make_env): no code.

part1:
  description: transformer, 4 leads on a 5.0 mm square grid
  body: {shape: box, size: [10.0, 10.0, 9.0], color: [0.12, 0.12, 0.12]}
  pins:
    - {pos: [-2.5, -2.5], size: [0.8]}
    - {pos: [2.5, -2.5], size: [0.8]}
    - {pos: [-2.5, 2.5], size: [0.8]}
    - {pos: [2.5, 2.5], size: [0.8]}
  default_board: pcb1

part2:
  description: transformer, 6 leads in 2 rows of 3 (5.0 x 3.0 mm pitch)
  body: {shape: box, size: [9.0, 11.0, 8.0], color: [0.90, 0.50, 0.10]}
  pins:
    - {pos: [-2.5, -3.0], size: [0.7]}
    - {pos: [-2.5, 0.0], size: [0.7]}
    - {pos: [-2.5, 3.0], size: [0.7]}
    - {pos: [2.5, -3.0], size: [0.7]}
    - {pos: [2.5, 0.0], size: [0.7]}
    - {pos: [2.5, 3.0], size: [0.7]}
  default_board: pcb1

part3:
  description: toroidal transformer, cylindrical body, 4 leads on a 7.5 x 5.0 mm grid
  body: {shape: cylinder, size: [13.0, 8.0], color: [0.20, 0.30, 0.70]}
  pins:
    - {pos: [-3.75, -2.5], size: [0.8]}
    - {pos: [3.75, -2.5], size: [0.8]}
    - {pos: [-3.75, 2.5], size: [0.8]}
    - {pos: [3.75, 2.5], size: [0.8]}
  default_board: pcb1

part4:
  description: transformer, 8 thin leads in 2 rows of 4 (7.5 x 2.5 mm pitch)
  body: {shape: box, size: [10.0, 12.0, 8.0], color: [0.90, 0.80, 0.20]}
  pins:
    - {pos: [-3.75, -3.75], size: [0.6]}
    - {pos: [-3.75, -1.25], size: [0.6]}
    - {pos: [-3.75, 1.25], size: [0.6]}
    - {pos: [-3.75, 3.75], size: [0.6]}
    - {pos: [3.75, -3.75], size: [0.6]}
    - {pos: [3.75, -1.25], size: [0.6]}
    - {pos: [3.75, 1.25], size: [0.6]}
    - {pos: [3.75, 3.75], size: [0.6]}
  default_board: pcb1

part5:
  description: transformer, 5 leads in a staggered 3 + 2 arrangement
  body: {shape: box, size: [13.0, 8.0, 9.0], color: [0.90, 0.90, 0.88]}
  pins:
    - {pos: [-5.0, -2.5], size: [0.8]}
    - {pos: [0.0, -2.5], size: [0.8]}
    - {pos: [5.0, -2.5], size: [0.8]}
    - {pos: [-2.5, 2.5], size: [0.8]}
    - {pos: [2.5, 2.5], size: [0.8]}
  default_board: pcb1

part6:
  description: choke, 3 thick leads in a row (5.0 mm pitch)
  body: {shape: box, size: [14.0, 6.0, 10.0], color: [0.70, 0.10, 0.10]}
  pins:
    - {pos: [-5.0, 0.0], size: [1.0]}
    - {pos: [0.0, 0.0], size: [1.0]}
    - {pos: [5.0, 0.0], size: [1.0]}
  default_board: pcb1

part7:
  description: transformer, 6 leads in 2 rows of 3 (3.5 mm pitch, rows 10 mm apart)
  body: {shape: box, size: [11.0, 13.0, 10.0], color: [0.40, 0.45, 0.55]}
  pins:
    - {pos: [-3.5, -5.0], size: [0.7]}
    - {pos: [0.0, -5.0], size: [0.7]}
    - {pos: [3.5, -5.0], size: [0.7]}
    - {pos: [-3.5, 5.0], size: [0.7]}
    - {pos: [0.0, 5.0], size: [0.7]}
    - {pos: [3.5, 5.0], size: [0.7]}
  default_board: pcb1

# 3D-printed blocks for the cross-domain test (thesis Fig. 4.4): pegs into a printed board, 2 mm clearance.
block1:
  description: printed block, square peg
  kind: block
  body: {shape: box, size: [20.0, 20.0, 10.0], color: [0.85, 0.20, 0.20]}
  pins: [{pos: [0.0, 0.0], shape: box, size: [10.0, 10.0], length: 8.0}]
  seat_depth: 5.0
  default_board: block_board

block2:
  description: printed block, rectangular peg
  kind: block
  body: {shape: box, size: [22.0, 16.0, 10.0], color: [0.20, 0.45, 0.85]}
  pins: [{pos: [0.0, 0.0], shape: box, size: [14.0, 7.0], length: 8.0}]
  seat_depth: 5.0
  default_board: block_board

block3:
  description: printed block, round peg (square hole)
  kind: block
  body: {shape: cylinder, size: [20.0, 10.0], color: [0.95, 0.75, 0.15]}
  pins: [{pos: [0.0, 0.0], shape: cylinder, size: [10.0], length: 8.0}]
  seat_depth: 5.0
  default_board: block_board

block4:
  description: printed block, cross-shaped peg
  kind: block
  body: {shape: box, size: [20.0, 20.0, 10.0], color: [0.25, 0.70, 0.35]}
  pins:
    - {pos: [0.0, 0.0], shape: box, size: [14.0, 5.0], length: 8.0}
    - {pos: [0.0, 0.0], shape: box, size: [5.0, 14.0], length: 8.0}
  seat_depth: 5.0
  default_board: block_board

block5:
  description: printed block, L-shaped peg
  kind: block
  body: {shape: box, size: [20.0, 20.0, 10.0], color: [0.60, 0.30, 0.75]}
  pins:
    - {pos: [0.0, -4.0], shape: box, size: [13.0, 5.0], length: 8.0}
    - {pos: [-4.0, 2.5], shape: box, size: [5.0, 8.0], length: 8.0}
  seat_depth: 5.0
  default_board: block_board

block6:
  description: printed block, two square pegs
  kind: block
  body: {shape: box, size: [22.0, 12.0, 10.0], color: [0.95, 0.95, 0.95]}
  pins:
    - {pos: [-5.5, 0.0], shape: box, size: [6.0, 6.0], length: 8.0}
    - {pos: [5.5, 0.0], shape: box, size: [6.0, 6.0], length: 8.0}
  seat_depth: 5.0
  default_board: block_board
