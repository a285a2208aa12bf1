"""A simulated fleet on this machine: ``unjam run`` (:mod:`.orchestrator`: a router, the
sim backend, a recorder and one agent process per robot), its metrics from the
recorder's log (:mod:`.fleet_metrics`), the agents' loop figures pooled over the fleet
(:mod:`.loop_figures`) and ``unjam bench fleet`` (:mod:`.fleet_bench`)."""
