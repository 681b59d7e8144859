"""Code the car's runtime and the offline tools both use: the bus (DBC message table, codec,
E2E protection), configuration loading, logging, clocks, the route map, the enveloping
filter and the CasADi build cache. It imports nothing of gateway outside this package,
nothing of sim, nmpc or the tools, so the plant and the tools can use it without pulling
in the runtime."""
