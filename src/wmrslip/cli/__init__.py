"""`wmrslip`: one command, one thin module per subcommand (`main` dispatches)."""
