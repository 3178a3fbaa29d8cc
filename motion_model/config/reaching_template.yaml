# Reaching as a template for `motion-model learn-segmentation`: the task of reaching_task.yaml
# (phases, variables, conditions, the target topic, the filter) with the onset and offset
# criteria left to learn from labelled boundaries (see juggling_template.yaml for the form).
# The search spaces are what one knows of a reach without tuning: the hand at rest moves at
# well under 0.1 m/s, a reach peaks at some 0.3 m/s or more; a stop holds for up to 0.1 s.
#
#   motion-model learn-segmentation data/reaching_demonstrations \
#       --labels data/segmentation_labels/reaching_labels.csv \
#       --task motion_model/config/reaching_template.yaml -o out/reaching_learned.yaml
format_version: 1
task: reaching
frame: world
cyclic: true
n_samples: 200
topics:
  pose: tracker/pose_1
  events: events
  targets:
    goal: target
filter:
  method: local_polynomial
  order: 2
  window_s: 0.1
  outlier_gate_m: 0.01
  max_rejected: 5
  max_acceleration: 20.0
targets:
  goal: null

phases:
  # Rest at home until the movement's onset.
  - name: rest
    variables: [x, y, z]
    conditions: [start.x, start.y, start.z, end.x, end.y, end.z]
    n_harmonics: 3
    duration: given
    end:
      - learn:
          min_duration_s: [0.0, 0.5]          # [s]
          candidates:
            - {criterion: speed_above, threshold: [0.01, 0.3], hold_s: [0.0, 0.1]}
      - {criterion: tau_complete}             # executing: the planned rest is over
      - {criterion: timeout, after_s: 10.0}

  # Reach to the target, until the movement's offset.
  - name: reach
    variables: [x, y, z]
    conditions: [start.x, start.y, start.z, end.x, end.y, end.z]
    n_harmonics: 8
    duration: regressed
    invalid_if_moved: [goal]
    end:
      - learn:
          min_duration_s: [0.0, 0.4]
          candidates:
            - {criterion: speed_below, threshold: [0.005, 0.1], peak_fraction: [0.01, 0.3],
               min_peak: [0.05, 0.5], hold_s: [0.0, 0.1]}
            - {criterion: position_reached, target: goal, radius: [0.002, 0.05]}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 3.0}

  # Hold at the target until the onset of the return.
  - name: hold
    variables: [x, y, z]
    conditions: [start.x, start.y, start.z, end.x, end.y, end.z]
    n_harmonics: 3
    duration: given
    end:
      - learn:
          min_duration_s: [0.0, 0.5]
          candidates:
            - {criterion: speed_above, threshold: [0.01, 0.3], hold_s: [0.0, 0.1]}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 10.0}

  # Return home, until the movement's offset.
  - name: return
    variables: [x, y, z]
    conditions: [start.x, start.y, start.z, end.x, end.y, end.z]
    n_harmonics: 8
    duration: regressed
    end:
      - learn:
          min_duration_s: [0.0, 0.4]
          candidates:
            - {criterion: speed_below, threshold: [0.005, 0.1], peak_fraction: [0.01, 0.3],
               min_peak: [0.05, 0.5], hold_s: [0.0, 0.1]}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 3.0}
