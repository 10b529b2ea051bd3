"""Run the quick benchmark and print its Table 5.2 rows against the thesis' values.

    python examples/read_the_benchmark.py
"""

from __future__ import annotations

from dynweisys.benchmark import THESIS_TABLE_5_2, run_benchmark


def main(out_dir: str = "benchmark_out", quick: bool = True) -> list[dict]:
    result = run_benchmark(out_dir=out_dir, quick=quick)
    thesis = dict(zip(THESIS_TABLE_5_2["payloads"], THESIS_TABLE_5_2["worst_pct_capacity"], strict=True))
    for row in result["table_5_2"]:
        m = row["payload kg"]
        print(f"{m} kg: worst {row['worst % capacity']:.2f} % of capacity (thesis {thesis.get(m, float('nan'))} %)")
    return result["table_5_2"]


if __name__ == "__main__":
    main()
