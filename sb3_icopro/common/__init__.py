"""Pieces shared by ICoPro and its baselines: the labeled buffer, losses, replay reading, segments."""
