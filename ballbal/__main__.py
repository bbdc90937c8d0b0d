from ballbal.cli import app

app()
