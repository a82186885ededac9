<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="msd_me" guid="{3b1e7a52-6f0d-4a6c-8f8a-2c1d4e5f6a70}"
  generationTool="tests/fmu/cfmu" variableNamingConvention="flat" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="msd_me" providesDirectionalDerivative="true"/>
  <ModelVariables>
    <ScalarVariable name="x1" valueReference="0" causality="local" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="x2" valueReference="1" causality="local" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="der(x1)" valueReference="2" causality="local" variability="continuous"><Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="der(x2)" valueReference="3" causality="local" variability="continuous"><Real derivative="2"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="4" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="5" causality="output" variability="continuous"><Real/></ScalarVariable>
    <ScalarVariable name="k" valueReference="6" causality="parameter" variability="fixed" initial="exact"><Real start="10000.0"/></ScalarVariable>
    <ScalarVariable name="c" valueReference="7" causality="parameter" variability="fixed" initial="exact"><Real start="10.0"/></ScalarVariable>
    <ScalarVariable name="stale" valueReference="8" causality="parameter" variability="fixed" initial="exact"><Real start="1.0"/></ScalarVariable>
    <ScalarVariable name="partial" valueReference="9" causality="parameter" variability="fixed" initial="exact"><Real start="1.0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="6"/></Outputs>
    <Derivatives><Unknown index="3"/><Unknown index="4"/></Derivatives>
    <InitialUnknowns><Unknown index="6"/><Unknown index="3"/><Unknown index="4"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
