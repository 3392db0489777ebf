<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="lag" guid="{5d1b7e3a-0c55-4f0e-9a51-3c0ffee0d001}"
  description="first-order lag with a discrete gain input and directional derivatives (meshflight test fixture)"
  generationTool="meshflight tests" variableNamingConvention="structured" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="lag" providesDirectionalDerivative="true"
    canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <DefaultExperiment startTime="0" stopTime="2"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local" variability="continuous" initial="exact">
      <Real start="0.5"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" causality="local" variability="continuous" initial="calculated">
      <Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous" initial="calculated">
      <Real/></ScalarVariable>
    <ScalarVariable name="a" valueReference="4" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.3"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="5" causality="input" variability="discrete">
      <Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="4" dependencies="1"/>
    </Outputs>
    <Derivatives>
      <Unknown index="2" dependencies="1 3 6"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2" dependencies="1 3 6"/>
      <Unknown index="4" dependencies="1"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
