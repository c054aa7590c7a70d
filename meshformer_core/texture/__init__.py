"""UV unwrapping and texture baking (colour and tangent-space normal maps)."""
