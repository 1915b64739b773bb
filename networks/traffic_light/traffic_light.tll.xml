<?xml version="1.0" encoding="UTF-8"?>
<!-- Static placeholder program (one link, index 0); the co-simulation overrides the state
     with trafficlight.setRedYellowGreenState. -->
<tlLogics xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/tllogic_file.xsd">
    <tlLogic id="light" type="static" programID="0" offset="0">
        <phase duration="1000" state="G"/>
        <!-- yellow only so that SUMO does not warn about a missing yellow phase -->
        <phase duration="3" state="y"/>
        <phase duration="1000" state="r"/>
    </tlLogic>
    <connection from="approach" to="exit" fromLane="0" toLane="0" tl="light" linkIndex="0"/>
</tlLogics>
