"""What a run looks like: figures, the 3D scene, HTML pages."""
