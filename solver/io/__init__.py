"""Reading and writing: the project tables, other programs' formats, images, the report."""
