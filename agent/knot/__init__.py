"""Knots of robots that stay stuck together, resolved by one joint plan.

:mod:`agent.knot.roadmap` the graph the plan moves on, :mod:`agent.knot.lacam` the
search for a plan, :mod:`agent.knot.schedule` the order its moves run in, and
:mod:`agent.knot.planner` when knots form, how they are planned and executed, and when
they are dropped.
"""
