"""raybench scenes: the scene model, loaders, generators and hard cases.

Knows no renderer and no harness: files and generators in, `Scene` out.
"""
from scenes.model import Camera, PointLight, Scene

__all__ = ["Camera", "PointLight", "Scene"]
