"""Long-term route planner (paper section 2.4): slab -> 2D obstacle map -> Voronoi roadmap ->
shortest route, validated by flying it with the vehicle model."""
