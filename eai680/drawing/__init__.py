"""Pictures of a patch: the circuit diagram (layout, route, symbols, svg) and strip charts."""
