"""The HTML report of a prediction folder (``page``) and its figures (``viz``)."""
