"""A camera pose in room coordinates and the conventions every command shares.

`rotation` maps room coordinates into camera coordinates (OpenCV's convention: x right, y down,
z along the optical axis), `position` is the optical centre in the room:
    x_cam = rotation @ (X_room - position)
`rpy_deg` is what the thesis reports: the three angles of cv2.RQDecomp3x3(rotation), in degrees.

The rig's camera looks straight up. At servo angle 0 its axes are the room's axes (image x along
room X, image y along room Y, optical axis up); the servo turns it about its optical axis, and a
tilt of the whole rig turns it about the room's X and Y axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


def rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class Pose:
    rotation: np.ndarray   # 3x3, room -> camera
    position: np.ndarray   # optical centre, room metres

    @classmethod
    def upward(cls, position, servo_deg: float = 0.0, tilt_x_deg: float = 0.0,
               tilt_y_deg: float = 0.0) -> "Pose":
        """The rig's camera at `position`, turned `servo_deg` about its axis, the rig tilted."""
        camera_to_room = rot_y(tilt_y_deg) @ rot_x(tilt_x_deg) @ rot_z(servo_deg)
        return cls(camera_to_room.T.copy(), np.asarray(position, dtype=np.float64))

    @classmethod
    def from_opencv(cls, rvec, tvec) -> "Pose":
        rotation, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
        tvec = np.asarray(tvec, dtype=np.float64).reshape(3)
        return cls(rotation, -rotation.T @ tvec)

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.rotation)[0].reshape(3)

    @property
    def tvec(self) -> np.ndarray:
        return -self.rotation @ self.position

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        roll, pitch, yaw = (float(a) for a in cv2.RQDecomp3x3(self.rotation)[0])
        return roll, pitch, yaw

    def to_camera(self, points_room: np.ndarray) -> np.ndarray:
        """Room points (N,3) in camera coordinates (N,3)."""
        return (np.asarray(points_room, dtype=np.float64) - self.position) @ self.rotation.T

    def angle_to(self, other: "Pose") -> float:
        """Rotation between two poses, degrees."""
        delta = self.rotation @ other.rotation.T
        return float(np.degrees(np.arccos(np.clip((np.trace(delta) - 1) / 2, -1, 1))))

    def to_json(self) -> dict:
        return {"position_m": [float(v) for v in self.position],
                "rotation": [[float(v) for v in row] for row in self.rotation],
                "rpy_deg": list(self.rpy_deg)}

    @classmethod
    def from_json(cls, doc: dict) -> "Pose":
        return cls(np.asarray(doc["rotation"], dtype=np.float64), np.asarray(doc["position_m"], dtype=np.float64))
