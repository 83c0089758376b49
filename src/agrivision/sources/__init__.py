"""Frame sources: what a pipeline reads, whatever the robot recorded.

* :mod:`.frames` - :class:`~.frames.FrameSource` (a rosbag, a simulator episode or a folder of
  images) yielding :class:`~.frames.Frame`\\ s with images by role, camera models, the pose, the
  odometry motion since the previous frame and the attitude, by one matching rule; frames it
  cannot complete are :class:`~.frames.SkippedFrame`\\ s with the reason;
* :mod:`.poses` - the pose sources: pose topics, dual-antenna RTK GNSS, IMU attitude.

Sources know nothing of any algorithm; every runner, ``guide``, ``segment`` and every
experiment reads through them.
"""
