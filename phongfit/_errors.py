"""The one exception type users see for bad input."""


class InputError(ValueError):
    """Bad input: says what is wrong and where (file and field when there is one).

    **Arguments:**

    - `message`: what is wrong and what was expected.
    - `file`: the file it was found in, if any.
    - `field`: the field (JSON path, array name) inside that file, if any.
    """

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        self.message = message
        self.file = file
        self.field = field
        parts = (file or "", f"field '{field}'" if field else "")
        where = ", ".join(p for p in parts if p)
        super().__init__(f"{where}: {message}" if where else message)
