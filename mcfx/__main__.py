from mcfx.cli import main

main()
