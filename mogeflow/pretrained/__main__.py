import sys

from mogeflow.pretrained import main

sys.exit(main(sys.argv[1:]))
