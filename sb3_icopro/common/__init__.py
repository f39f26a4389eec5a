"""Pieces shared by ICoPro and its baselines: the corrective loop (:mod:`sb3_icopro.common.corrective`), query
selection, the labeled buffer, losses and diagnostics, policies, replay reading, batching, segments."""
