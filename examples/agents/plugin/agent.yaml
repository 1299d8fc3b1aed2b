# An installed plugin (docs/agents.md): `pip install examples/agents/plugin` registers the
# kind `order_mix` (entry-point group marketsim.agents); this folder is then an entrant as it is.
agent: order_mix
params: {surplus_ratio: 1.0}
