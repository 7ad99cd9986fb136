"""The subcommands of ``ntdm`` (ntdm.cli), one module each, and the argument parsers they share."""


def comma_list(text: str) -> tuple[str, ...]:
    """A comma-separated command-line list -> its non-empty items, stripped: ``"L0, L3,"`` ->
    ``("L0", "L3")``."""
    return tuple(x.strip() for x in text.split(",") if x.strip())
