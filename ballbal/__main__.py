from ballbal.cli import main

main()
