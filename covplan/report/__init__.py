"""`covplan report`: the paper's figures, the coverage audit and the HTML page."""
