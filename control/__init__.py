"""Control: the networks, motion mediation (eq. 2-3), the QP filter and the servo loop.

May import ``twin``, ``perception`` and ``drivers`` (the import rule: docs/architecture.md).
"""
