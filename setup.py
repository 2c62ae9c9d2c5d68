"""The build's one compiled part: the block KKT solver that Ipopt loads as its linear solver
(mecc_nlp/methods/nlp/blockkkt.c, through Ipopt's ``hsllib`` option; see
mecc_nlp/methods/nlp/kkt.py). Everything else is configured in pyproject.toml.

The extension is optional: without a C compiler the install goes on and the NLP uses MUMPS, which
ships inside CasADi's Ipopt. The library is not a Python module (it has no module init function): it
is only ever opened by Ipopt.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "mecc_nlp.methods.nlp._blockkkt",
            sources=["mecc_nlp/methods/nlp/blockkkt.c"],
            extra_compile_args=["-O3"],
            optional=True,
        )
    ]
)
