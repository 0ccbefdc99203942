# Boards with true through-holes. Lengths in mm (board frame: centre of the board, top surface z = 0).
# footprints: part name -> (x, y) of that part's footprint; holes are cut for every footprint,
# each `clearance` mm wider than its pin. distractors: components already placed (PCBA).

pcb1:
  description: PCB layout 1, green laminate
  laminate_color: [0.05, 0.35, 0.12]
  clearance: 0.4
  footprints:
    part1: [0.0, 0.0]
    part2: [-34.0, -34.0]
    part3: [0.0, -34.0]
    part4: [34.0, -34.0]
    part5: [-34.0, 0.0]
    part6: [34.0, 0.0]
    part7: [-34.0, 34.0]

pcb2:
  description: PCB layout 2, blue laminate, tighter holes, other arrangement
  laminate_color: [0.08, 0.18, 0.50]
  clearance: 0.3
  footprints:
    part1: [34.0, 34.0]
    part2: [0.0, 0.0]
    part3: [-34.0, 0.0]
    part4: [0.0, 34.0]
    part5: [34.0, -34.0]
    part6: [-34.0, -34.0]
    part7: [34.0, 0.0]

pcb3:
  description: PCB layout 3, dark red laminate, wider holes, other arrangement
  laminate_color: [0.40, 0.08, 0.08]
  pad_color: [0.80, 0.80, 0.82]
  clearance: 0.5
  footprints:
    part1: [-34.0, 34.0]
    part2: [34.0, 0.0]
    part3: [0.0, 34.0]
    part4: [-34.0, -34.0]
    part5: [0.0, -34.0]
    part6: [34.0, 34.0]
    part7: [0.0, 0.0]

pcba1:
  description: PCB layout 1 partially assembled - other components placed around the target (visual distractors)
  laminate_color: [0.05, 0.35, 0.12]
  clearance: 0.4
  footprints:
    part1: [0.0, 0.0]
    part2: [-34.0, -34.0]
    part3: [0.0, -34.0]
    part4: [34.0, -34.0]
    part5: [-34.0, 0.0]
    part6: [34.0, 0.0]
    part7: [-34.0, 34.0]
  distractors:
    - {pos: [0.0, 24.0], shape: box, size: [10.0, 6.0, 8.0], color: [0.90, 0.90, 0.88]}
    - {pos: [19.0, 19.0], shape: cylinder, size: [8.0, 11.0], color: [0.10, 0.10, 0.55]}
    - {pos: [-19.0, 19.0], shape: box, size: [6.0, 6.0, 6.0], color: [0.90, 0.50, 0.10]}
    - {pos: [19.0, -19.0], shape: box, size: [7.0, 4.0, 5.0], color: [0.15, 0.15, 0.15]}
    - {pos: [-19.0, -19.0], shape: cylinder, size: [6.0, 9.0], color: [0.70, 0.10, 0.10]}
    - {pos: [34.0, 34.0], shape: box, size: [12.0, 12.0, 9.0], color: [0.90, 0.80, 0.20]}

block_board:
  description: 3D-printed board for the printed blocks, 2 mm clearance
  size: [150.0, 110.0]
  thickness: 10.0
  clearance: 2.0
  laminate_color: [0.55, 0.55, 0.58]
  pad_color: [0.35, 0.35, 0.38]
  pad_width: 1.0
  footprints:
    block1: [-45.0, -25.0]
    block2: [0.0, -25.0]
    block3: [45.0, -25.0]
    block4: [-45.0, 25.0]
    block5: [0.0, 25.0]
    block6: [45.0, 25.0]
