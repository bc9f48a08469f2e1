from skyseg_edge.cli import main

raise SystemExit(main())
