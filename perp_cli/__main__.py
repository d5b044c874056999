from perp_cli.cli import app

app(prog_name="perp")
