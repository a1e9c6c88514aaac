from pourcli.cli import main

main()
