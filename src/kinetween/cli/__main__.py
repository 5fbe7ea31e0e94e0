from kinetween.cli import main

raise SystemExit(main())
