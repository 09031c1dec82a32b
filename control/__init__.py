"""vico.control: KUKA LWR IV model, visual coordination task, TA / PG / QP laws, closed-loop simulation."""
