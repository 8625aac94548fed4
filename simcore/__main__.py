from simcore.commands.cli import main

raise SystemExit(main())
