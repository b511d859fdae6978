from s2r_cli.cli.app import main

main()
