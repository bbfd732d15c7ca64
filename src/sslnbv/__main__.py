from sslnbv.cli import main

main()
