from dataclasses import dataclass
@dataclass
class StepAdvice: pass
def advise_step(*a, **k): raise NotImplementedError
def check_step(*a, **k): raise NotImplementedError
