"""Decentralized neural block control: RHONN identifier, EKF training, block control."""
