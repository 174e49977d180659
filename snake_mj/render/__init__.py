"""Offscreen rendering: GL backend (gl), scene and frames (scene), MP4 (video). No command-line parsing here."""
