"""The demo: train from the bundled bag, juggle in the simulated loop, measure and draw it.

``motion-model demo`` (:mod:`motion_model.demo.run`); the loop's configuration and the options
the demo and the soak share (:mod:`~motion_model.demo.loop_config`); the loop's child
processes (:mod:`~motion_model.demo.processes`, shared with the multi-process tests and the
soak), the recording node (:mod:`~motion_model.demo.monitor`), the deterministic in-process
loop (:mod:`~motion_model.demo.lockstep`, console script ``juggling_sim``). What a run did, all
ROS-free: its record (:mod:`~motion_model.demo.run_log`), the shape distance
(:mod:`~motion_model.demo.shape`), the figures (:mod:`~motion_model.demo.metrics`), their words
(:mod:`~motion_model.demo.report_text`) and the pictures (:mod:`~motion_model.demo.pictures`).
"""
