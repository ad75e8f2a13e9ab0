"""Scripts and modules that tests hand to a child process (plants, slow imports, kill points)."""
