"""A simulated fleet on this machine: ``unjam run`` (:mod:`.orchestrator`: a router, the
sim backend, a recorder and one agent process per robot, followed by :mod:`.monitor`),
its metrics from the recorder's log (:mod:`.fleet_metrics`), the agents' loop figures
pooled over the fleet (:mod:`.loop_figures`), ``unjam bench fleet`` (:mod:`.fleet_bench`)
and these commands (:mod:`.cli`)."""
