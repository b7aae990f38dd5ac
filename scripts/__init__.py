"""Developer scripts (packaging); not part of the extension zip."""
