"""Reading /tf back in tests: one transform dict (translation, rotation_xyzw) as a 4×4 matrix, and a chain of
them from the world."""
import numpy as np


def matrix(tf: dict) -> np.ndarray:
    x, y, z, w = tf["rotation_xyzw"]
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = tf["translation"]
    return m


def chained(transforms: list[dict]) -> list[np.ndarray]:
    """World ← each frame of a chain (each transform relative to the one before)."""
    out, pose = [], np.eye(4)
    for tf in transforms:
        pose = pose @ matrix(tf)
        out.append(pose)
    return out
