"""The commands behind ``sa-moe``: each reads its config node and drives the library."""
