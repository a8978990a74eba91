"""Sensor blobs in OpenScene's formats: camera JPEGs and LiDAR PCD files (the export's logs and its second stage)."""

from __future__ import annotations

import io

import cv2
import numpy as np

JPEG_QUALITY = 95
LIDAR_FOLDER = "MergedPointCloud"  # OpenScene's folder of the merged point clouds, beside the CAM_* folders


def camera_folder(name: str) -> str:
    """OpenScene's key and blob folder of a camera: ``cam_f0`` -> ``CAM_F0`` (NAVSIM lower-cases the keys of
    ``cams``)."""
    return name.upper()


def encode_jpeg(image: np.ndarray, name: str, token: str) -> bytes:
    """JPEG bytes (quality JPEG_QUALITY) of an (H, W, 3) uint8 RGB image; ``name`` / ``token`` name it in errors."""
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise OSError(f"could not encode {name} of {token} as JPEG")
    return jpg.tobytes()


def encode_pcd(lidar_pc: np.ndarray) -> bytes:
    """PCD v0.7 binary bytes of a (6, N) point cloud: x y z intensity ring lidar_info, all float32."""
    points = np.ascontiguousarray(np.asarray(lidar_pc, dtype=np.float32).T)  # (N, 6)
    n = len(points)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\nFIELDS x y z intensity ring lidar_info\nSIZE 4 4 4 4 4 4\nTYPE F F F F F F\n"
        f"COUNT 1 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    return header.encode("ascii") + points.tobytes()


def decode_pcd(data: bytes) -> np.ndarray:
    """Inverse of :func:`encode_pcd` (for checks without nuplan-devkit): (6, N) float32."""
    stream = io.BytesIO(data)
    n = 0
    while True:
        line = stream.readline().decode("ascii").strip()
        if line.startswith("POINTS"):
            n = int(line.split()[1])
        if line.startswith("DATA"):
            break
    return np.frombuffer(stream.read(), dtype=np.float32).reshape(n, 6).T.copy()
