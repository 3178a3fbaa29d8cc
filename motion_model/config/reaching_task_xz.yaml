# The reaching task in the x-z plane: the bundled recording's reaches as a planar arm can make
# them (y is not modelled; the arm holds it). config/reaching_task.yaml is the 3-D task; this
# file differs from it only in the variables and conditions. Its description:
# Reaching in 3-D, centre-out with target jumps (the double-step paradigm): the hand rests at
# home, reaches to a target in front of the body when it appears, holds there, and returns.
# On some reaches the target jumps soon after the movement's onset and the hand is corrected
# on the way. The movements are cut by the hand's speed, as reaching studies do: onset when
# the speed rises above a threshold and stays there, offset when it falls below a fraction of
# the movement's peak speed and stays there.
# Read by motion_model.core.segmentation.TaskSpec (schema in core/segmentation/spec.py): the
# phase_segmenter and trajectory_server nodes and `motion-model train` all segment with it.
# Thresholds were chosen on the virtual person (motion_model.sim.reaching, seeds 1-3: tracker
# noise 0.5 mm at 240 Hz, tremor 0.1 mm, reach peak speeds 0.5-1.3 m/s).
format_version: 1            # task-file schema version
task: reaching_xz
frame: world                 # x forward, y to the left, z up, the shoulder at the origin [m]
cyclic: true                 # after 'return' comes 'rest' again; recordings are synchronised
                             # on the end of 'return' before the first 'rest'
n_samples: 200               # M: points of the uniform tau grid each demonstration is fitted on
topics:
  pose: tracker/pose_1       # PoseStamped of the hand (Polhemus station 1) in a recording
  events: events             # WorldEvent stream (the reaching world sends none; read if there)
  targets:
    goal: target             # geometry_msgs/PointStamped: the world's target, one message when
                             # it appears (the go signal) and one when it jumps

# The causal differentiator the speed criteria look at: a quadratic least-squares fit over the
# last 100 ms (25 samples at 240 Hz), twice the juggling task's window. The speed criteria take
# its velocity at the window's middle sample, 50 ms back (symmetric: no overshoot when the hand
# stops): at rest, tracker noise and tremor leave 0.006 m/s of speed there (median; at most
# 0.02 m/s on seeds 1-3). The newest sample's velocity would leave 0.022 m/s (at most
# 0.074 m/s) and overshoot by up to 0.1 m/s after a brisk stop, which the offset takes for
# motion: with it, and the same thresholds, offsets came up to 103 samples (0.43 s) late.
filter:
  method: local_polynomial
  order: 2                   # polynomial order, 2 or 3
  window_s: 0.1              # [s]
  outlier_gate_m: 0.01       # a sample 1 cm off the prediction is a tracker glitch [m]
  max_rejected: 5            # ...unless it persists for more than 5 samples (a real jump)
  max_acceleration: 20.0     # [m/s^2] a reach's largest is about 12 (0.4 m in 0.45 s): the gate
                             # widens by a dt^2 / 2, dt the time since the last sample used

# Points the phases refer to. null: set at runtime, from the `target` topic in a recording (see
# topics) and by the world on the robot.
targets:
  goal: null                 # where the reach goes

phases:
  # Rest: the hand holds still at home (tremor, a slow drift) until it moves off towards the
  # target. Onset: the speed above 0.05 m/s (2.5 times the rest's largest speed) for 50 ms;
  # the boundary is the first of those samples, known 100 ms later (the window's half and the
  # hold). An absolute threshold: at the onset the reach's peak is still to come. On seeds
  # 1-3 the onsets are within 4 samples (17 ms) of where the true speed passes 5 % of its
  # peak (0.03-0.065 m/s).
  - name: rest
    variables: [x, z]        # modelled coordinates, in model order: the plane of a planar arm
    conditions: [start.x, start.z, end.x, end.z]   # Q: start and end [m]
    n_harmonics: 3           # N: a rest is nearly constant
    duration: given          # T: drawn (uniform over the observed range) when executed
    min_duration_s: 0.2      # [s] no onset right after the offset of the return
    end:
      - {criterion: speed_above, threshold: 0.05, hold_s: 0.05}          # [m/s], [s]
      - {criterion: tau_complete}          # executing: the planned rest is over
      - {criterion: timeout, after_s: 10.0}                              # [s], invalid

  # Reach: from home to the target. Offset: the speed below 5 % of the reach's running peak
  # (its highest speed so far: known at every sample, and past its peak that is the peak),
  # and below 0.03 m/s in any case (a floor above the rest's 0.02 m/s), for 50 ms; armed
  # once the reach has been faster than 0.2 m/s (a reach peaks at 0.5 m/s or more). On seeds
  # 1-3 the offsets are 0-3 samples (at most 13 ms) after the true 5 % point. A reach whose
  # target jumped (the goal moved during it) was corrected on the way: it is kept out of the
  # demonstrations (reason speed_below+target_moved:goal), and the robot replans such a jump
  # from the plain reach (eq. 10).
  - name: reach
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 8           # reconstructs the bell-shaped reach to well under a millimetre
    duration: regressed      # T: from Q, longer reaches take longer (0.4-1.2 s)
    min_duration_s: 0.25
    invalid_if_moved: [goal]
    end:
      - {criterion: speed_below, peak_fraction: 0.05, threshold: 0.03,   # [m/s]
         min_peak: 0.2, hold_s: 0.05}                                     # [m/s], [s]
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 3.0}

  # Hold: at the target, until the hand moves off home again (as for rest).
  - name: hold
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 3
    duration: given
    min_duration_s: 0.2
    end:
      - {criterion: speed_above, threshold: 0.05, hold_s: 0.05}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 10.0}

  # Return: back home (as for reach; its target never jumps).
  - name: return
    variables: [x, z]
    conditions: [start.x, start.z, end.x, end.z]
    n_harmonics: 8
    duration: regressed
    min_duration_s: 0.25
    end:
      - {criterion: speed_below, peak_fraction: 0.05, threshold: 0.03, min_peak: 0.2,
         hold_s: 0.05}
      - {criterion: tau_complete}
      - {criterion: timeout, after_s: 3.0}
