"""City terrain: loading, OSM import, default city, cleaning, BVH collision queries."""
