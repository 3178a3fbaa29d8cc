# One-ball juggling as a template for `motion-model learn-segmentation`: the task of
# juggling_task.yaml (phases, variables, conditions, constraints, the filter) with the end
# criteria that cut a recording left to learn from labelled boundaries. Each phase's
# `- learn:` slot lists the kinds of criterion to try and their search space (a number: kept;
# [low, high]: searched; a list of names: searched among them; a key left out: the default
# of docs/learned-segmentation.md); the command fills it with the one that ends the labelled
# segments on their samples, and the other criteria stay as written: those the robot's
# executor ends a phase by (position_reached with the targets the server sets, tau_complete)
# and the timeouts. The search spaces are what one knows of a hand without tuning: it
# decelerates at up to some 40 m/s^2 and moves at up to a few m/s.
#
#   motion-model learn-segmentation data/juggling_demonstrations \
#       --labels data/segmentation_labels/juggling_labels.yaml \
#       --task motion_model/config/juggling_template.yaml -o out/juggling_learned.yaml
format_version: 1
task: juggling
frame: world
cyclic: true
n_samples: 200
topics:
  pose: tracker/pose_1
  events: events
filter:
  method: local_polynomial
  order: 2
  window_s: 0.05
  outlier_gate_m: 0.01
  max_rejected: 5
  max_acceleration: 100.0
targets:
  bottom: null
  home: null

phases:
  # Toss: the wind-up dip, the throw, a sharp stop that lets the ball go.
  - name: toss
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 12
    duration: given
    constraints:
      final_velocity: {x: from_demonstrations, z: from_demonstrations}
      free_conditions: [end.x, end.z, duration]
    end:
      - learn:
          min_duration_s: [0.0, 0.4]          # [s]
          candidates:
            - {criterion: acceleration_below, component: [x, z], threshold: [-40.0, -2.0],
               min_velocity: [-1.0, 1.0]}     # [m/s^2], [m/s]
            - {criterion: velocity_sign_change, component: [x, z]}
      - {criterion: tau_complete}             # executing: the plan is over
      - {criterion: timeout, after_s: 3.0}

  # Down: from the release to the bottom point, where the hand turns up.
  - name: down
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 10
    duration: given
    end:
      - {criterion: position_reached, target: bottom, radius: 0.01}   # executing
      - learn:
          min_duration_s: [0.0, 0.3]
          candidates:
            - {criterion: velocity_sign_change, component: [x, z]}
            - {criterion: acceleration_below, component: [x, z], threshold: [-40.0, 40.0],
               min_velocity: [-1.0, 1.0]}
            # the vertical speed alone, below a threshold: the hand stops going down
            - {criterion: speed_below, components: [z], threshold: [0.005, 0.2],
               peak_fraction: null, min_peak: [0.1, 1.0], hold_s: [0.0, 0.02]}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 1.5}

  # Catch: from the bottom point to the ball, ended by a world event.
  - name: catch
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 10
    duration: world
    end:
      - learn:
          min_duration_s: [0.0, 0.3]
          candidates: [event]                 # among the recording's event names
      - {criterion: event, name: drop, valid: false}   # the ball fell: not a catch
      - {criterion: timeout, after_s: 1.5}

  # Return: carrying the ball back to the starting point, arriving from below.
  - name: return
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 10
    duration: given
    end:
      - {criterion: position_reached, target: home, radius: 0.01}     # executing
      - learn:
          min_duration_s: [0.0, 0.5]
          candidates:
            - {criterion: velocity_sign_change, component: [x, z]}
            - {criterion: acceleration_below, component: [x, z], threshold: [-40.0, 40.0],
               min_velocity: [-1.0, 1.0]}
            - {criterion: speed_below, components: [z], threshold: [0.005, 0.2],
               peak_fraction: null, min_peak: [0.1, 1.0], hold_s: [0.0, 0.02]}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 3.0}
