"""Input helpers shared by the figure scripts: one error type and the JSON reader."""

import json


class InputError(Exception):
    """Bad or missing input; the scripts print it as one line and exit non-zero."""


def read_json(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found")
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not valid JSON ({e})")
