mode: per_primitive
