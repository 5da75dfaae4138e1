<?xml version="1.0" encoding="UTF-8"?>
<!-- sumo-gui view: real-world scheme; track the traffic by selecting a vehicle. -->
<viewsettings>
    <scheme name="real world"/>
    <viewport zoom="300" x="300" y="0"/>
</viewsettings>
