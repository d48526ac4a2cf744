from s2s.cli.app import main

if __name__ == "__main__":  # worker processes (spawn) import this module again: do not re-run the CLI
    main()
