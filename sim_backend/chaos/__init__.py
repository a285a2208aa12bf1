"""``unjam chaos``: a fleet on test hosts (Linux network namespaces) under injected faults.

- :mod:`.plan`: chaos plans (TOML) and their validation;
- :mod:`.netns`: the hosts (namespaces, veth links, a bridge at the hub, nftables);
- :mod:`.reaper`: removes a run's hosts and processes when the run dies;
- :mod:`.toxiproxy`: latency, bandwidth and resets on TCP links;
- :mod:`.faults`: what each fault does when it begins and ends;
- :mod:`.runner`: :func:`~.runner.run_plan`, a plan run end to end;
- :mod:`.report`: the report cell of a run and the text table;
- :mod:`.cli`: the ``chaos`` subcommand and ``unjam run --hosts``.

Submodules are imported on demand (the reaper starts on this package alone).
"""
