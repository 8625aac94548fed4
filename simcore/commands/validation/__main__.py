import sys

from simcore.commands.validation.report import main

sys.exit(main())
