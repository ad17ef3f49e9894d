"""MAVLink and log I/O: decoding IMU messages into the core's :class:`aligner.imu.ImuBatch`,
and log readers (tlog, PX4 ULog). Links (serial, UDP, TCP) come with the live service."""
