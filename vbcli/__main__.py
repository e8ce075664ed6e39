from vbcli.cli import main

main()
