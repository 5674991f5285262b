"""The public API's names (``cellsim.__all__``, ``cellsim.api``): one list, in a module of its own so that
the package and ``cellsim.api`` both read it without importing each other."""

API = ("Cost", "DmaPlan", "FnSpec", "HostCall", "Machine", "PeerBuffer", "Sweep", "TaskGraph", "calibrate_kernel",
       "get_device", "graph_machine", "load_machine", "load_plugin", "load_profile", "make_model", "matches",
       "read_results", "register_graph", "register_kernel", "run_functional", "run_sweep", "simulate",
       "summarise")
