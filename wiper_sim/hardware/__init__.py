"""The physical cell behind the trial interfaces: the iiwa over ROS (iiwa_stack or lbr_fri_ros2_stack), the humidifier over serial, the camera over
OpenCV, and the safety guards. Each adapter imports its hardware library (pyserial, roslibpy, cv2) only when
constructed, so `import wiper_sim.hardware` works without the `hardware` extra.
"""

from wiper_sim.hardware.safety import (
    DryRunArm,
    HardwareNotEnabledError,
    SafeArm,
    SafetyError,
    SafetyLimits,
    require_hardware_flag,
)

__all__ = [
    "DryRunArm", "HardwareNotEnabledError", "SafeArm", "SafetyError", "SafetyLimits", "require_hardware_flag",
    "SerialHumidifier", "IiwaRosArm", "LbrFriRos2Arm", "OpenCvCamera",
]


def __getattr__(name):
    if name == "SerialHumidifier":
        from wiper_sim.hardware.humidifier_serial import SerialHumidifier

        return SerialHumidifier
    if name == "IiwaRosArm":
        from wiper_sim.hardware.iiwa_ros import IiwaRosArm

        return IiwaRosArm
    if name == "LbrFriRos2Arm":
        from wiper_sim.hardware.lbr_fri_ros2 import LbrFriRos2Arm

        return LbrFriRos2Arm
    if name == "OpenCvCamera":
        from wiper_sim.hardware.camera import OpenCvCamera

        return OpenCvCamera
    raise AttributeError(f"module 'wiper_sim.hardware' has no attribute {name!r}")
