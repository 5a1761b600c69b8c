"""Grasp generation. So far: hand-designed top grasps of upright boxes (examples, oracle benchmark sets)."""
