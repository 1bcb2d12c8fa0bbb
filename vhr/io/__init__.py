"""File formats: images (EXR linear, PNG sRGB), meshes, calibration, atomic writes."""
