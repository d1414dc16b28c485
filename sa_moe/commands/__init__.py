"""The commands behind ``sa-moe``: each reads its config node and drives the library."""


def override_key(override: str) -> str:
    """The key of a command-line override: ``+train.tasks={...}`` -> ``train.tasks``."""
    return override.split("=", 1)[0].lstrip("+~")
