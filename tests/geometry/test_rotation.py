import math

import torch

from ggpt.geometry import (angle_between, axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quaternion,
                           quaternion_to_matrix, rotation_angle)


def test_axis_angle_roundtrip_and_orthonormal():
    v = torch.randn(100, 3)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(100, 1) * 3.0
    R = axis_angle_to_matrix(v)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(100, 3, 3), atol=1e-5)
    assert torch.allclose(torch.det(R), torch.ones(100), atol=1e-5)
    assert torch.allclose(matrix_to_axis_angle(R), v, atol=1e-4)


def test_quaternion_roundtrip():
    R = axis_angle_to_matrix(torch.randn(50, 3))
    assert torch.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-5)


def test_rotation_angle_known_value():
    R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.radians(30.0)]))
    assert abs(float(rotation_angle(R)) - 30.0) < 1e-3


def test_angle_between():
    assert abs(float(angle_between(torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]))) - 90.0) < 1e-4
    assert float(angle_between(torch.zeros(3), torch.tensor([0.0, 1, 0]))) == 0.0
