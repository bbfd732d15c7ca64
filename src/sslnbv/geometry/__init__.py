"""Plain functions on arrays: poses, cameras, clouds and the IG metric of Eq. (2)."""

from sslnbv.geometry.camera import CameraIntrinsics, camera_rays
from sslnbv.geometry.pose import Pose, look_at

__all__ = ["CameraIntrinsics", "Pose", "camera_rays", "look_at"]
