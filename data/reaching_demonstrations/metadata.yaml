rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    command: python scripts/make_reaching_bag.py --seed 1 --trials 36 --rate 240
    generator: motion_model.sim.reaching
    ground_truth: ground_truth.json
    jumps: '12'
    rate_hz: '240'
    seed: '1'
    trials: '36'
  duration:
    nanoseconds: 119554166667
  files:
  - duration:
      nanoseconds: 119554166667
    message_count: 28742
    path: reaching_demonstrations.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 28742
  relative_file_paths:
  - reaching_demonstrations.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 28694
    topic_metadata:
      name: /tracker/pose_1
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 0
    topic_metadata:
      name: /events
      offered_qos_profiles: []
      serialization_format: cdr
      type: motion_model_interfaces/msg/WorldEvent
      type_description_hash: 
        RIHS01_d0e1eb7ce10e1cfd513addba9e7fd7b825d6c3ad1c90e0575a09746804cfbe0f
  - message_count: 48
    topic_metadata:
      name: /target
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PointStamped
      type_description_hash: 
        RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
  version: 9
