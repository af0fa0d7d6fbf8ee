"""python -m data_prep.builtin OUT_DIR [--size tiny|small|full] [--seed 0] [--no-real]"""

from __future__ import annotations

import argparse

from data_prep.builtin.corpus import SIZES, build_corpus


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m data_prep.builtin",
                                     description="Generate the built-in motion corpus "
                                                 "(HumanML3D layout) into OUT_DIR.")
    parser.add_argument("out_dir")
    parser.add_argument("--size", choices=sorted(SIZES), default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-real", action="store_true",
                        help="leave out the real motion-capture fixture clips")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    path = build_corpus(args.out_dir, size=args.size, seed=args.seed,
                        include_real=not args.no_real, workers=args.workers)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
