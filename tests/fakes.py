"""Test doubles shared by several test files."""

import numpy as np


class DiscMap:
    """A fake CostmapLike: free space with disc obstacles, ROS-like inflation."""

    def __init__(self, discs=(), robot_radius_m=0.3, inflation_radius_m=0.55):
        self.discs = np.asarray(discs, dtype=float).reshape(-1, 3)
        self.r = robot_radius_m
        self.big_r = inflation_radius_m

    def clearance_at(self, xy, interpolation=None):  # exact: no interpolation to pick
        xy = np.asarray(xy, dtype=float)
        if self.discs.shape[0] == 0:
            return np.full(xy.shape[:-1], 10.0)
        d = np.linalg.norm(xy[..., None, :] - self.discs[:, :2], axis=-1) - self.discs[:, 2]
        return np.maximum(np.min(d, axis=-1), 0.0)

    def cost_at(self, xy):
        c = self.clearance_at(xy)
        decay = np.exp(-10.0 * (c - self.r))
        return np.where(c <= self.r, 1.0, np.where(c >= self.big_r, 0.0, decay))
