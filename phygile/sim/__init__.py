"""Batched physics for the GMT: a backend-agnostic state interface (torch) and its MuJoCo CPU backend."""
