# reaching_world: the reaching task's targets, some of which jump (nodes/reaching_world.py).
/reaching_world:
  ros__parameters:
    # Seed of the targets, the jumps and their times. Read only.
    seed: 0
    # The box the targets are drawn from (uniform), [x, y, z] in frame_id [m]: the bundled
    # reaching recording's workspace (motion_model.sim.reaching.ReachStyle). Read only.
    target_min: [0.48, -0.2, -0.12]
    target_max: [0.68, 0.2, 0.16]
    # A third of the reaches: the target jumps 0.1-0.3 s after the reach phase starts, by
    # 0.08-0.14 m, mostly sideways (the double-step paradigm, as the person of the recording
    # saw it). Read only.
    jump_fraction: 0.3333333333333333
    jump_after_onset_s: [0.1, 0.3]
    jump_m: [0.08, 0.14]
    # The phase that starts a target, and the one at whose start it goes out again (the hand
    # holds at it). Read only.
    reach_phase: reach
    hold_phase: hold
    # How often a due jump is looked for [Hz]. Read only.
    rate_hz: 100.0
    # Frame of `target`; the hand poses are read in it. Read only.
    frame_id: world
