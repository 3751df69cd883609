"""The virtualised twin: HIRO in MuJoCo, the table scene, the wrist camera and goal poses.

Imports ``perception`` only (DESIGN.md §2).
"""
