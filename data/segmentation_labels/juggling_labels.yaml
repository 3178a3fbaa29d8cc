# Written by scripts/make_segmentation_labels.py from the simulator's truth: the first 5 cycles of
# data/juggling_demonstrations without a fumble or a tracker glitch (cycles 1, 2, 4, 5, 6).
format_version: 1
task: juggling
segments:
  - {phase: toss, start_s: 3.070833, end_s: 3.533333, cycle: 1}
  - {phase: down, start_s: 3.533333, end_s: 3.8875, cycle: 1}
  - {phase: catch, start_s: 3.8875, end_s: 4.229167, cycle: 1}
  - {phase: return, start_s: 4.229167, end_s: 5.033333, cycle: 1}
  - {phase: toss, start_s: 5.033333, end_s: 5.4875, cycle: 2}
  - {phase: down, start_s: 5.4875, end_s: 5.858333, cycle: 2}
  - {phase: catch, start_s: 5.858333, end_s: 6.1875, cycle: 2}
  - {phase: return, start_s: 6.1875, end_s: 6.8875, cycle: 2}
  - {phase: toss, start_s: 8.8, end_s: 9.254167, cycle: 4}
  - {phase: down, start_s: 9.254167, end_s: 9.629167, cycle: 4}
  - {phase: catch, start_s: 9.629167, end_s: 9.966667, cycle: 4}
  - {phase: return, start_s: 9.966667, end_s: 10.658333, cycle: 4}
  - {phase: toss, start_s: 10.658333, end_s: 11.116667, cycle: 5}
  - {phase: down, start_s: 11.116667, end_s: 11.454167, cycle: 5}
  - {phase: catch, start_s: 11.454167, end_s: 11.7625, cycle: 5}
  - {phase: return, start_s: 11.7625, end_s: 12.591667, cycle: 5}
  - {phase: toss, start_s: 12.591667, end_s: 13.079167, cycle: 6}
  - {phase: down, start_s: 13.079167, end_s: 13.441667, cycle: 6}
  - {phase: catch, start_s: 13.441667, end_s: 13.7875, cycle: 6}
  - {phase: return, start_s: 13.7875, end_s: 14.595833, cycle: 6}
