"""The calibration core: geometry, kinematics, the device equation and identification.

Pure numpy/scipy; no I/O besides reading and writing geometry TOML.
"""

from calib.device import device_position, device_readings
from calib.errors import GeometryError, IdentificationError, InputError
from calib.extension import EXTENSION_NAMES, parse_extensions
from calib.geometry import Geometry
from calib.identification import IdentificationResult, IdentifyOptions, identify
from calib.kinematics import ForwardResult, forward_kinematics, inverse_kinematics, pose_jacobian
from calib.measurements import Measurements, SensorNoise
from calib.parameters import PARAMETER_NAMES, ParameterSpace
from calib.rigs import hexaslide, home_pose

__all__ = [
    "EXTENSION_NAMES",
    "PARAMETER_NAMES",
    "ForwardResult",
    "Geometry",
    "GeometryError",
    "IdentificationError",
    "IdentificationResult",
    "IdentifyOptions",
    "InputError",
    "Measurements",
    "ParameterSpace",
    "SensorNoise",
    "device_position",
    "device_readings",
    "forward_kinematics",
    "hexaslide",
    "home_pose",
    "identify",
    "inverse_kinematics",
    "parse_extensions",
    "pose_jacobian",
]
